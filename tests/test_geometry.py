"""Geometry helpers against closed forms: winding number, inside distance, thinned wall samples,
the self-intersection check's candidate pairs against brute force, the face winding repair, and
channels closer than a voxel kept apart in the voxel mask."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from autonav.geometry import (
    CoarseWalls,
    inside_distance,
    prepare_lumen,
    surface_samples,
    voxelize,
    voxelize_with_walls,
    wind_consistently,
    winding_number,
)
from autonav.meshcheck import _candidate_pairs, self_intersections


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=10.0)


def test_winding_number_is_one_inside_zero_outside_and_flips_with_the_winding(sphere):
    pts = np.array([[0.0, 0.0, 0.0], [9.5, 0.0, 0.0], [0.0, -9.5, 1.0], [10.5, 0.0, 0.0], [0.0, 0.0, 40.0]])
    w = winding_number(sphere, pts)
    assert np.allclose(w, [1, 1, 1, 0, 0], atol=1e-6)
    inv = sphere.copy()
    inv.invert()
    assert np.allclose(winding_number(inv, pts), [-1, -1, -1, 0, 0], atol=1e-6)


def test_inside_distance_matches_scipy_and_a_slab():
    rng = np.random.default_rng(3)
    mask = np.zeros((30, 24, 18), bool)
    mask[3:27, 4:20, 5:13] = True
    mask &= rng.random(mask.shape) > 0.05  # holes make it irregular
    d = inside_distance(mask, 0.25)
    assert np.allclose(d, ndimage.distance_transform_edt(mask, sampling=0.25), atol=1e-5)
    slab = np.zeros((5, 5, 11), bool)
    slab[:, :, 1:10] = True  # along z the nearest outside voxel is at z = 0 or z = 10
    assert np.allclose(inside_distance(slab)[2, 2, 1:10], np.minimum(np.arange(1, 10), 10 - np.arange(1, 10)))


def test_coarse_wall_levels_keep_a_deep_points_distance_within_half_a_percent(sphere):
    pts = surface_samples(sphere, 0.1)
    walls = CoarseWalls(pts, 0.1)
    q = np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 0.5], [0.0, 0.0, 8.0]])
    depth = 10.0 - np.linalg.norm(q, axis=1)
    level = walls.level_for(depth)
    assert level[0] >= 3 and level[2] <= 1  # the centre asks a coarse level, a point near the wall a fine one
    d, near = walls.nearest(q, level)
    assert np.all(np.abs(d - depth) <= 0.005 * depth + 0.01)
    # Every answer is one of the samples, so it lies on the wall.
    assert np.allclose(np.linalg.norm(near, axis=1), 10.0, atol=0.05)


def test_candidate_pairs_are_exactly_the_overlapping_boxes():
    rng = np.random.default_rng(7)
    # Faces of very different sizes, some long slivers: the case a uniform grid handles badly.
    c = rng.uniform(0, 50, (400, 1, 3))
    tri = c + rng.normal(0, 1, (400, 3, 3)) * rng.choice([0.2, 1.0, 8.0], (400, 1, 1))
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    brute = {
        (i, j)
        for i in range(len(tri))
        for j in range(i + 1, len(tri))
        if np.all(lo[i] <= hi[j]) and np.all(lo[j] <= hi[i])
    }
    got = _candidate_pairs(tri)
    assert len(got) == len(brute) and set(map(tuple, got.tolist())) == brute


def test_two_crossing_spheres_cross_along_their_circle():
    # Spheres of 10 mm, centres 10 mm apart: they cross on a circle of radius sqrt(75) mm in the
    # plane x = 5 mm (exactly: the two icospheres are mirror images across it). The crossing
    # segments of all face pairs make up that curve (on the polyhedra, a little inside it),
    # each piece once.
    a = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    b = a.copy()
    b.apply_translation([10.0, 0.0, 0.0])
    both = trimesh.util.concatenate([a, b])
    hits = self_intersections(both.vertices, both.faces, limit=100_000)
    rho = np.sqrt(75.0)
    assert len(hits) > 50
    assert np.all(np.abs(hits.points_mm[:, 0] - 5.0) < 1e-6)
    assert np.all(np.abs(np.hypot(hits.points_mm[:, 1], hits.points_mm[:, 2]) - rho) < 0.1)
    assert abs(hits.total_length_mm - 2 * np.pi * rho) < 0.01 * 2 * np.pi * rho
    assert len(set(map(tuple, hits.pairs.tolist()))) == len(hits)
    # Each sphere alone does not cross itself.
    assert len(self_intersections(a.vertices, a.faces)) == 0


def _flipped(mesh: trimesh.Trimesh, share: float, seed: int) -> trimesh.Trimesh:
    f = np.asarray(mesh.faces).copy()
    sel = np.random.default_rng(seed).random(len(f)) < share
    f[sel] = f[sel][:, ::-1]
    return trimesh.Trimesh(np.asarray(mesh.vertices), f, process=False)


def test_wind_consistently_restores_each_shells_winding_up_to_its_sign():
    # Two shells: a torus (genus 1) and a sphere beside it, 30 % of the faces turned over.
    torus = trimesh.creation.torus(20.0, 3.0, major_sections=64, minor_sections=16)
    ball = trimesh.creation.icosphere(subdivisions=3, radius=5.0)
    ball.apply_translation([60.0, 0.0, 0.0])
    good = trimesh.util.concatenate([torus, ball])
    bad = _flipped(good, 0.3, seed=3)
    assert not bad.is_winding_consistent
    assert wind_consistently(bad)
    assert bad.is_winding_consistent
    agree = np.einsum("ij,ij->i", bad.face_normals, good.face_normals)
    shell = np.r_[np.zeros(len(torus.faces), int), np.ones(len(ball.faces), int)]
    for k in (0, 1):  # each shell all as before or all turned over
        assert np.all(agree[shell == k] > 0.99) or np.all(agree[shell == k] < -0.99)
    # The same faces as trimesh's own face-by-face walk, once both are turned outward.
    ref = _flipped(good, 0.3, seed=3)
    trimesh.repair.fix_winding(ref)
    for m in (bad, ref):
        for piece in m.split(only_watertight=False):
            assert piece.is_winding_consistent
    assert np.array_equal(np.sort(bad.faces, axis=1), np.sort(ref.faces, axis=1))


def test_prepare_lumen_rewinds_a_tube_whose_faces_are_mixed_and_says_so():
    tube = trimesh.creation.cylinder(radius=2.0, height=40.0, sections=48)
    lumen = prepare_lumen(_flipped(tube, 0.5, seed=1), "mixed.stl")
    assert lumen.mesh.is_winding_consistent and lumen.mesh.volume > 0
    assert abs(lumen.mesh.volume - tube.volume) < 1e-6 * tube.volume
    assert "made face winding consistent" in lumen.repairs


def _two_slabs(gap_mm: float, tilt_deg: float = 0.0) -> trimesh.Trimesh:
    """Two 20 x 4 x 4 mm boxes side by side along x, ``gap_mm`` apart, turned about y and z."""
    a = trimesh.creation.box((4.0, 20.0, 4.0))
    b = a.copy()
    b.apply_translation([4.0 + gap_mm, 0.0, 0.0])
    m = trimesh.util.concatenate([a, b])
    r = trimesh.transformations.euler_matrix(0.0, np.radians(0.7 * tilt_deg), np.radians(tilt_deg))
    return m.apply_transform(r)


def test_walls_thinner_than_a_voxel_are_found_exactly_where_they_run():
    pitch = 0.8
    mask, origin, walls, boundary = voxelize_with_walls(_two_slabs(0.2), pitch)
    ref, _ = voxelize(_two_slabs(0.2), pitch)
    assert np.array_equal(mask, ref)  # the same inside as ray parity along z
    assert walls[1].sum() == 0 and walls[2].sum() == 0
    i, j, k = np.nonzero(walls[0])
    assert len(i) > 0
    # Every flagged pair straddles the 0.2 mm gap between x = 2.0 and 2.2 mm.
    x_lo, x_hi = origin[0] + i * pitch, origin[0] + (i + 1) * pitch
    assert np.all((x_lo < 2.0) & (x_hi > 2.2))
    # Each of those pairs is inside on both sides; no wall in one box alone.
    assert np.all(mask[i, j, k] & mask[i + 1, j, k])
    _, _, solo, _ = voxelize_with_walls(trimesh.creation.box((4.0, 20.0, 4.0)), pitch)
    assert sum(int(w.sum()) for w in solo) == 0


@pytest.mark.parametrize("gap_mm, tilt_deg", [(0.2, 0.0), (0.5, 17.0), (1.0, 33.0)])
def test_boxes_closer_than_a_voxel_diagonal_stay_two_pieces_of_the_mask(gap_mm, tilt_deg):
    from autonav.geometry import lumen_geometry

    mesh = _two_slabs(gap_mm, tilt_deg)
    lumen = prepare_lumen(mesh, "two boxes")
    geo = lumen_geometry(lumen, 0.8)
    inside, _ = voxelize(lumen.mesh, 0.8, pad=3)
    full = np.ones((3, 3, 3), bool)
    # Without the cut the voxels of the two boxes touch (at faces, edges or corners) ...
    assert ndimage.label(inside, full)[1] == 1
    # ... with it they are two 26-connected pieces, having lost only voxels beside the gap.
    assert ndimage.label(np.asarray(geo.mask), full)[1] == 2
    assert geo.cut is not None
    cut = np.argwhere(geo.cut)
    c = geo.origin_mm + cut * geo.pitch_mm
    assert np.all(geo.wall_distance(c) < 0.8 * np.sqrt(3))
    # About one layer of voxels along the 20 x 4 mm face beside the gap (more when seen obliquely).
    assert len(cut) <= 2.0 * 20 * 4 / 0.8**2
    # The voxels left out are inside all the same: the SDF stays positive there.
    assert np.all(np.asarray(geo.sdf.values_mm)[tuple(cut.T)] > 0)


def test_the_apex_between_two_branches_keeps_its_voxels():
    # Two 1 mm branches leaving a trunk at +-10 degrees: near the apex of the outside wedge
    # between them voxels touch across it, but a few face steps inside join them anyway, so
    # nothing is left out there (leaving one out dents a branch two voxels across).
    import manifold3d as mf
    from scipy.spatial import cKDTree

    from autonav.geometry import auto_pitch, separate_channels, wall_spacing

    j = np.array([30.0, 0.0, 0.0])
    parts = [
        mf.Manifold.cylinder(30.0, 1.0, 1.0, 48).rotate((0.0, 90.0, 0.0)),
        mf.Manifold.sphere(1.0, 48).translate(tuple(j)),
    ]
    for ang in (10.0, -10.0):
        parts.append(
            mf.Manifold.cylinder(30.0, 1.0, 1.0, 48)
            .rotate((0.0, 90.0, 0.0))
            .rotate((0.0, 0.0, ang))
            .translate(tuple(j))
        )
    g = mf.Manifold.batch_boolean(parts, mf.OpType.Add).to_mesh64()
    lumen = prepare_lumen(
        trimesh.Trimesh(np.asarray(g.vert_properties)[:, :3], np.asarray(g.tri_verts), process=False), "Y"
    )
    pitch = auto_pitch(lumen.mesh, open_ends_mm=lumen.open_ends_mm)
    mask, origin, walls, boundary = voxelize_with_walls(lumen.mesh, pitch, pad=3)
    wall, faces = surface_samples(lumen.mesh, wall_spacing(pitch), return_faces=True)
    args = (mask, walls, boundary, origin, pitch, lumen.mesh, cKDTree(wall), faces, wall_spacing(pitch))
    assert separate_channels(*args, detour_steps=0).sum() > 0  # the contacts are there
    assert separate_channels(*args).sum() == 0


def test_stray_open_fragments_beside_a_lumen_are_dropped_not_capped(recwarn):
    # A clipping tool can leave a face or two apart from the surface; capped, each would be a
    # shell of no volume counted as an open end (and trimesh warns dividing by its volume).
    tube = trimesh.creation.cylinder(radius=3.0, height=40.0, sections=32)
    v0 = len(tube.vertices)
    # Off every plane through the origin, so that each encloses some "volume" with it as trimesh
    # counts an open shell's (a sliver in such a plane is already dropped as enclosing none).
    slivers = np.array(
        [[30.0, 0, 10], [30.5, 0, 10.2], [30.0, 0.5, 10.4], [0, 30.0, 5], [0.4, 30.0, 5.3], [0, 30.4, 5.2]]
    )
    mesh = trimesh.Trimesh(
        np.vstack([tube.vertices, slivers]),
        np.vstack([tube.faces, [[v0, v0 + 1, v0 + 2], [v0 + 3, v0 + 4, v0 + 5]]]),
        process=False,
    )
    lumen = prepare_lumen(mesh, "tube+slivers.stl")
    assert any("dropped 2 stray open fragment(s) (2 faces" in r for r in lumen.repairs)
    assert len(lumen.open_ends_mm) == 0 and lumen.mesh.is_watertight
    assert abs(lumen.mesh.volume - tube.volume) < 1e-6 * tube.volume
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
