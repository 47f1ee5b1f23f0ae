"""The failure classes of the generality issue (#14), each on a mesh made here with known truth.

1. a valid boolean-union mesh refused; 2. real one-cell dead ends pruned; 3. a long trunk lost;
4. a sphere junction read as a small loop; 5. a blob (a closed sphere) and a lumen metres long;
6. what the standard suite found after them: small cycles at a fan's joint, a hair that survives
   the voxel-level pruning, junction cells side by side, corridors a little taller than wide.
"""

from __future__ import annotations

import math

import manifold3d as mf
import networkx as nx
import numpy as np
import pytest
import trimesh

from autonav.geometry import inscribed_radii, prepare_lumen, read_mesh, thinnest_diameter
from autonav.meshcheck import self_intersections
from autonav.planning.centerline import branch_significance, extract_centerline, slab_rotation
from autonav.planning.compare import score_against_pieces
from autonav.planning.route import plan_route
from autonav.world import TruthPiece

from .conftest import SEG, box_corridor, to_mesh, tube, union


def _loops(cl) -> int:  # type: ignore[no-untyped-def]
    g = nx.Graph(cl.graph)
    return int(cl.graph.number_of_edges() - g.number_of_nodes() + nx.number_connected_components(g))


def _stl_round_trip(m: trimesh.Trimesh, tmp_path) -> trimesh.Trimesh:  # type: ignore[no-untyped-def]
    p = tmp_path / "lumen.stl"
    m.export(p)
    return read_mesh(p)


# ------------------------------------------------------------------ 1. valid meshes are accepted


def _box_maze() -> tuple[mf.Manifold, list[tuple[tuple[float, float], tuple[float, float]]]]:
    """A 3 x 3 perfect maze of 5 mm square corridors on a 12 mm grid (boxes and cell cubes unioned)."""
    cell, w = 12.0, 5.0
    links = [((0, 0), (1, 0)), ((1, 0), (2, 0)), ((1, 0), (1, 1)), ((1, 1), (1, 2)), ((1, 1), (0, 1)),
             ((0, 1), (0, 2)), ((1, 2), (2, 2)), ((2, 2), (2, 1))]  # fmt: skip
    parts = []
    for a, b in links:
        pa, pb = np.array(a) * cell, np.array(b) * cell
        lo, hi = np.minimum(pa, pb) - w / 2, np.maximum(pa, pb) + w / 2
        parts.append(mf.Manifold.cube((*(hi - lo), w), center=True).translate((*((lo + hi) / 2), 0.0)))
    return mf.Manifold.batch_boolean(parts, mf.OpType.Add), [
        ((a[0] * cell, a[1] * cell), (b[0] * cell, b[1] * cell)) for a, b in links
    ]


def test_boolean_union_maze_is_accepted_after_an_stl_round_trip(tmp_path):
    m, links = _box_maze()
    mesh = _stl_round_trip(to_mesh(m), tmp_path)
    lumen = prepare_lumen(mesh, "maze.stl")
    assert lumen.mesh.is_watertight
    assert abs(lumen.mesh.volume - m.volume()) < 1e-3 * m.volume()
    # No face pair of a valid union crosses.
    assert len(self_intersections(lumen.mesh.vertices, lumen.mesh.faces)) == 0


def test_zero_area_sliver_faces_are_kept_so_the_surface_stays_closed():
    # Split one edge of a box with a vertex on it: the two faces beside the split get a zero-area
    # sliver partner. Dropping "degenerate" faces here used to open a hole.
    box = trimesh.creation.box([10.0, 10.0, 10.0])
    v = np.vstack([box.vertices, [[5.0, 5.0, 0.0]]])  # the middle of the edge (5, 5, -5)-(5, 5, 5)
    f = box.faces.tolist()
    # Find the two faces on that edge and split each at the new vertex.
    a = int(np.nonzero(np.all(np.isclose(box.vertices, [5, 5, -5]), axis=1))[0][0])
    b = int(np.nonzero(np.all(np.isclose(box.vertices, [5, 5, 5]), axis=1))[0][0])
    mid = len(v) - 1
    out = []
    for tri in f:
        if a in tri and b in tri:
            i = tri.index(a)
            t = tri[i:] + tri[:i]  # rotate so the face starts at a
            if t[1] == b:
                out += [[a, mid, t[2]], [mid, b, t[2]]]
            else:  # t = [a, c, b]
                out += [[a, t[1], mid], [mid, t[1], b]]
        else:
            out.append(tri)
    out.append([a, b, mid])  # a zero-area face along the split edge, and its twin
    out.append([b, a, mid])
    mesh = trimesh.Trimesh(v, np.array(out), process=False)
    lumen = prepare_lumen(mesh, "slivers")
    assert lumen.mesh.is_watertight
    assert abs(lumen.mesh.volume - 1000.0) < 1e-6


def test_a_lumen_modelled_in_metres_is_still_a_lumen(y_junction):
    # The same Y at 1/1000 scale (a user's model in metres): merging vertices at an absolute
    # 1e-6 once joined distinct seam vertices and refused it as "not closed".
    mm = extract_centerline(y_junction)
    small = y_junction.copy()
    small.apply_scale(0.001)
    lumen = prepare_lumen(small, "metres.stl")
    assert lumen.mesh.is_watertight and len(lumen.mesh.faces) == len(y_junction.faces)
    m = extract_centerline(lumen)
    assert (len(m.endpoints), len(m.junctions), _loops(m)) == (len(mm.endpoints), len(mm.junctions), 0) == (3, 1, 0)
    r = 2.0e-3  # the tubes' radius, in the model's unit
    for p in m.graph.nodes[m.junctions[0]]["position_mm"], *(m.graph.nodes[e]["position_mm"] for e in m.endpoints):
        near = min(np.linalg.norm(p - 1e-3 * mm.graph.nodes[n]["position_mm"]) for n in mm.graph.nodes)
        assert near < 0.3 * r


def test_faces_written_twice_are_dropped_and_named(y_junction):
    f = np.asarray(y_junction.faces)
    extra = f[:20].copy()
    extra[:5] = extra[:5, ::-1]  # some copies with the other winding
    mesh = trimesh.Trimesh(y_junction.vertices, np.vstack([f, extra]), process=False)
    lumen = prepare_lumen(mesh, "twice.stl")
    assert lumen.mesh.is_watertight and len(lumen.mesh.faces) == len(f)
    assert abs(lumen.mesh.volume - y_junction.volume) < 1e-9 * y_junction.volume
    assert "removed 15 duplicated faces" in lumen.repairs  # written twice the same way
    assert "removed 5 faces that repeat another one wound the other way" in lumen.repairs
    cl = extract_centerline(lumen)
    assert (len(cl.endpoints), len(cl.junctions)) == (3, 1)


def test_an_obliquely_cut_open_vessel_keeps_the_pitch_of_its_channel():
    # A 4 mm tube open at both ends, one end cut at about 50 degrees (as a hand-trimmed vessel
    # is). The fan that caps that cut meets the wall at an acute angle, and the balls in that
    # wedge once set the thinnest channel: 0.4 mm instead of 4 mm, a 0.08 mm pitch and 5 s.
    c = trimesh.creation.cylinder(radius=2.0, height=40.0, sections=48)
    v = np.asarray(c.vertices).copy()
    on_axis = np.hypot(v[:, 0], v[:, 1]) < 1e-9
    keep = ~on_axis[np.asarray(c.faces)].any(axis=1)  # drop the two cap fans: an open tube
    low = v[:, 2] < -19.0
    v[low, 2] += 1.2 * v[low, 0]  # the lower rim now runs from z = -22.4 to -17.6
    open_tube = trimesh.Trimesh(v, np.asarray(c.faces)[keep], process=False)
    lumen = prepare_lumen(open_tube, "oblique.stl")
    assert len(lumen.open_ends_mm) == 2
    assert 2 * 2.0 * 0.9 < thinnest_diameter(lumen.mesh, open_ends_mm=lumen.open_ends_mm) <= 2 * 2.0 * 1.01
    cl = extract_centerline(lumen)
    assert cl.pitch_mm > 0.7  # a fifth of the 4 mm channel, as for the closed tube
    assert (len(cl.endpoints), len(cl.junctions)) == (2, 0)
    assert all(cl.graph.nodes[e]["open_end"] for e in cl.endpoints)


def test_a_pinhole_in_the_wall_is_closed_but_is_no_open_end():
    # A 40 mm tube open at both ends, and one face missing from its side wall near x = 20 (a
    # segmentation's pinhole). Read as a third open end, it once pulled the nearest end node
    # 18 mm along the tube onto the wall.
    m = to_mesh(tube((0, 0, 0), (40, 0, 0), 2.0).refine_to_length(1.0))
    m.merge_vertices()
    n = np.asarray(m.face_normals)
    cen = np.asarray(m.triangles_center)
    ends = np.abs(n[:, 0]) > 0.9
    side = np.flatnonzero(~ends)
    pin = side[np.argmin(np.abs(cen[side, 0] - 20.0))]
    keep = ~ends
    keep[pin] = False
    lumen = prepare_lumen(trimesh.Trimesh(m.vertices, m.faces[keep], process=False), "pinhole.stl")
    assert lumen.mesh.is_watertight
    assert sorted(np.round(lumen.open_ends_mm[:, 0]).tolist()) == [0.0, 40.0]
    assert any(r.startswith("closed 1 hole(s) in the wall") for r in lumen.repairs)
    cl = extract_centerline(lumen)
    assert (len(cl.endpoints), len(cl.junctions)) == (2, 0)
    xs = sorted(float(cl.graph.nodes[e]["position_mm"][0]) for e in cl.endpoints)
    assert abs(xs[0]) < 0.1 and abs(xs[1] - 40.0) < 0.1
    assert all(cl.graph.nodes[e]["open_end"] for e in cl.endpoints)


def test_a_speck_inside_a_lumen_is_dropped_and_a_blocks_channel_is_still_its_cavity():
    # A closed 1 mm bubble inside a 60 mm tube (left by a segmentation) once made the tube read
    # as a phantom block and the bubble as its channel.
    tubem = to_mesh(tube((0, 0, 0), (60, 0, 0), 4.0))
    bubble = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    bubble.apply_translation([30.0, 0.0, 0.0])
    lumen = prepare_lumen(trimesh.util.concatenate([tubem, bubble]), "speck.stl")
    assert abs(lumen.mesh.volume - tubem.volume) < 1e-6 * tubem.volume
    assert any(r.startswith("dropped 1 small closed shell(s) inside the lumen") for r in lumen.repairs)
    # A block with one channel through it: the channel is the lumen.
    block = to_mesh(
        mf.Manifold.cube((70.0, 20.0, 20.0), center=True).translate((30.0, 0.0, 0.0)) - tube((0, 0, 0), (60, 0, 0), 4.0)
    )
    cav = prepare_lumen(block, "block.stl")
    assert abs(cav.mesh.volume - tubem.volume) < 1e-3 * tubem.volume
    assert any("inner shell" in r for r in cav.repairs)


def test_two_faces_crossing_far_apart_are_found_and_adjacent_ones_are_not():
    a = trimesh.creation.box([10.0, 10.0, 10.0])
    assert len(self_intersections(a.vertices, a.faces)) == 0
    b = a.copy()
    b.apply_translation([5.0, 5.0, 5.0])
    both = trimesh.util.concatenate([a, b])
    hits = self_intersections(both.vertices, both.faces)
    assert len(hits) > 0
    # Every reported point lies on both boxes' surfaces: a wall of one inside the other.
    assert np.all(np.abs(hits.points_mm).max(axis=1) <= 5.0 + 1e-9)
    assert np.all(np.abs(hits.points_mm - 5.0).max(axis=1) <= 5.0 + 1e-9)


# ------------------------------------------------------------------ 2. real dead ends are kept


def test_one_cell_dead_ends_of_a_perfect_maze_are_kept():
    m, links = _box_maze()
    cl = extract_centerline(to_mesh(m))
    deg: dict[tuple[float, float], int] = {}
    for a, b in links:
        deg[a] = deg.get(a, 0) + 1
        deg[b] = deg.get(b, 0) + 1
    ends = [c for c, k in deg.items() if k == 1]
    juncs = [c for c, k in deg.items() if k >= 3]
    assert (len(cl.endpoints), len(cl.junctions), _loops(cl)) == (len(ends), len(juncs), 0)
    # Each true junction has an extracted junction within a quarter corridor.
    jp = np.array([cl.graph.nodes[n]["position_mm"][:2] for n in cl.junctions])
    for c in juncs:
        assert np.min(np.linalg.norm(jp - np.array(c), axis=1)) < 0.25 * 5.0


def test_significance_separates_corner_hairs_from_a_short_dead_end():
    # A square 6 mm corridor along x with a dead end going +y from x = 20 that sticks out
    # 9 mm (three radii) past the corridor's wall, as in the issue.
    h = 3.0
    bar = mf.Manifold.cube((40.0, 2 * h, 2 * h), center=True).translate((20.0, 0.0, 0.0))
    stub = mf.Manifold.cube((2 * h, 9.0 + h, 2 * h), center=True).translate((20.0, (9.0 + h) / 2, 0.0))
    lumen = prepare_lumen(to_mesh(bar + stub))
    from autonav.geometry import lumen_geometry

    geo = lumen_geometry(lumen, 0.25)
    radius = geo.sdf
    j = np.array([20.0, 0.0, 0.0])
    # Its axis ends a radius before the end wall (y = 12), as the extraction trims it.
    stub_axis = np.column_stack([np.full(40, 20.0), np.linspace(0, 9.0, 40), np.zeros(40)])
    # A medial-axis hair from the corridor's axis to a corner of its cross-section, as thinning leaves.
    hair = np.column_stack([np.full(20, 5.0), np.linspace(0, 2.4, 20), np.linspace(0, 2.4, 20)])
    real = branch_significance(stub_axis, j, h, radius)
    fake = branch_significance(hair, np.array([5.0, 0.0, 0.0]), h, radius)
    assert real > 2.5 > 2.2 > fake  # 2.5: the default threshold


# ------------------------------------------------------------------ 3-4. trunks and junction spheres


def _trunk_and_cones(sphere: bool) -> tuple[trimesh.Trimesh, list[TruthPiece]]:
    """Trunk 50 mm, radius 3 mm, splitting at (50, 0, 0) into three 45 mm cones (3 -> 1 mm) 40 degrees apart."""
    j = np.array([50.0, 0.0, 0.0])
    parts = [tube((0, 0, 0), j, 3.0)]
    pieces = [TruthPiece((0.0, 0.0, 0.0), tuple(j), 3.0, 3.0)]
    for ang in (-40.0, 0.0, 40.0):
        e = j + 45.0 * np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang)), 0.0])
        parts.append(tube(j, e, 3.0, 1.0))
        pieces.append(TruthPiece(tuple(j), tuple(e), 3.0, 1.0))
    parts.append(mf.Manifold.sphere(4.0 if sphere else 3.0, SEG).translate(tuple(j)))
    return union(*parts), pieces


@pytest.mark.parametrize("sphere", [False, True], ids=["plain", "sphere-junction"])
def test_long_trunk_into_three_cones_is_one_junction_with_the_trunk_kept(sphere):
    mesh, pieces = _trunk_and_cones(sphere)
    cl = extract_centerline(mesh)
    assert (len(cl.endpoints), len(cl.junctions), _loops(cl)) == (4, 1, 0)
    sc = score_against_pieces(cl, pieces, junction_zone="overlap")
    assert sc.coverage > 0.95
    assert sc.mean_dev_rel <= 0.1 and sc.max_dev_rel <= 0.3
    assert sc.median_radius_err_rel <= 0.1
    # The trunk's closed start end is found within 1.5 radii of where the trunk begins.
    ends = np.array([cl.graph.nodes[n]["position_mm"] for n in cl.endpoints])
    assert np.min(np.linalg.norm(ends - [0.0, 0.0, 0.0], axis=1)) <= 1.5 * 3.0


# ------------------------------------------------------------------ 5. blobs and sizes


def test_a_closed_sphere_is_a_lumen_and_can_be_planned_in():
    blob = trimesh.creation.uv_sphere(10.0, count=[64, 64])
    lumen = prepare_lumen(blob)
    assert 2 * 10.0 * 0.9 < thinnest_diameter(lumen.mesh) <= 2 * 10.0 * 1.01
    cl = extract_centerline(lumen)
    assert cl.components == 1 and cl.graph.number_of_nodes() >= 1
    route = plan_route(cl, np.array([-5.0, 0.0, 0.0]), np.array([5.0, 0.0, 0.0]), 1.0)
    assert route.length_mm == pytest.approx(10.0, rel=0.2)


def test_inscribed_radii_of_a_tube_are_its_radius():
    m = to_mesh(tube((0, 0, 0), (60, 0, 0), 2.5))
    p, r, opposite = inscribed_radii(m)
    side = (p[:, 0] > 5) & (p[:, 0] < 55)
    assert np.median(r[side & opposite]) == pytest.approx(2.5, rel=0.02)


def test_a_ten_metre_box_gets_a_grid_that_fits():
    box = trimesh.creation.box([10_000.0, 200.0, 200.0])
    cl = extract_centerline(box)
    assert cl.pitch_mm > 1.0  # the voxel caps, not the 1 mm ceiling
    assert len(cl.endpoints) == 2 and len(cl.junctions) == 0
    length = sum(d["length_mm"] for _, _, d in cl.graph.edges(data=True))
    assert 10_000.0 - 2 * 200.0 < length < 10_000.0


def test_a_goal_in_a_tip_thinner_than_a_voxel_is_inside_the_lumen():
    from autonav.errors import InfeasibleRouteError, PointOutsideLumenError
    from autonav.planning.centerline import CenterlineSettings

    cone = to_mesh(tube((0, 0, 0), (40, 0, 0), 2.0, 0.2))
    cl = extract_centerline(cone, CenterlineSettings(pitch_mm=0.5))
    goal = np.array([39.8, 0.0, 0.0])  # lumen radius about 0.2 mm: inside the mesh, outside the voxels
    assert float(cl.geometry.sdf(goal[None])[0]) <= 0 and cone.contains(goal[None])[0]
    try:
        plan_route(cl, np.array([2.0, 0.0, 0.0]), goal, 0.05)
    except InfeasibleRouteError:
        pass  # a refusal for the robot's size is right; "outside the lumen" would not be
    with pytest.raises(PointOutsideLumenError):
        plan_route(cl, np.array([2.0, 0.0, 0.0]), np.array([39.8, 1.0, 0.0]), 0.05)


# ------------------------------------------------------------------ 6. cycles, hairs, close junctions


def test_the_surface_genus_counts_the_lumens_handles(torus):
    from autonav.planning.centerline import surface_genus

    assert surface_genus(to_mesh(tube((0, 0, 0), (30, 0, 0), 2.0))) == 0
    assert surface_genus(torus) == 1
    shifted = torus.copy()
    shifted.apply_translation((28.0, 0.0, 0.0))  # two rings overlapping on the x axis: two handles
    rings = [
        mf.Manifold(
            mf.Mesh(vert_properties=np.asarray(t.vertices, np.float32), tri_verts=np.asarray(t.faces, np.uint32))
        )
        for t in (torus, shifted)
    ]
    assert surface_genus(to_mesh(rings[0] + rings[1])) == 2
    opened = trimesh.Trimesh(torus.vertices, torus.faces[:-4], process=False)
    assert surface_genus(opened) is None  # holes: no count is trusted


def test_a_fan_of_four_cones_is_one_junction_without_small_cycles(tmp_path):
    """A generated trunk into four cones 97 degrees apart with a sharp joint (its truth from the generator).

    Its medial axis splits into several close branch points joined in small cycles; the surface's
    genus (0) says no cycle is real, so they are contracted into one junction.
    """
    from autonav.worldgen.tree import ConesParams, generate_cones

    gen = generate_cones(
        ConesParams(
            n_cones=4,
            fan_deg=96.944,
            trunk_length_mm=57.82,
            trunk_diameter_mm=5.432,
            cone_length_mm=35.46,
            junction="sharp",
            robot_diameter_mm=1.152,
        ),  # fmt: skip
        seed=538,
    )
    world = gen.world(tmp_path / "cones")
    cl = extract_centerline(world.lumen)
    assert (len(cl.endpoints), len(cl.junctions), _loops(cl)) == (gen.truth.ends, gen.truth.junctions, 0) == (5, 1, 0)
    sc = score_against_pieces(cl, world.truth_centerline, junction_zone="overlap")
    assert sc.coverage > 0.95 and sc.max_dev_rel <= 0.3


def test_a_fan_whose_cone_tips_set_the_pitch_is_coarsened_only_as_far_as_its_box_needs(tmp_path):
    """Five voxels across this fan's thinnest tip would put 6.6e6 voxels in its 84 x 61 x 5 mm box
    (over the 6e6 cap); the pitch coarsens toward 3.2 across it until the box holds 2e6, and the
    tips and the joint stay right."""
    from autonav.geometry import MIN_CHANNEL_VOXELS, auto_pitch
    from autonav.worldgen.tree import ConesParams, generate_cones

    gen = generate_cones(
        ConesParams(
            n_cones=4,
            fan_deg=84.0,
            trunk_length_mm=40.0,
            trunk_diameter_mm=5.0,
            cone_length_mm=45.0,
            tip_diameters_mm=(0.6, 0.9, 1.4, 2.0),
            junction="sphere",
            robot_diameter_mm=1.2,
        ),  # fmt: skip
        seed=4242,
    )
    world = gen.world(tmp_path / "fan")
    mesh, ends = world.lumen.mesh, world.lumen.open_ends_mm
    thin = thinnest_diameter(mesh, open_ends_mm=ends)
    assert 0.6 <= thin < 0.9  # the thinnest tip (0.6 mm at its end) sets the channel
    box = float(np.prod(mesh.extents))
    fine = auto_pitch(mesh, 1e12, 1e12, open_ends_mm=ends, work_voxels=1e12)  # no caps
    pitch = auto_pitch(mesh, open_ends_mm=ends)
    assert fine == pytest.approx(thin / 5)
    assert box / fine**3 > 6e6
    assert fine < pitch < thin / MIN_CHANNEL_VOXELS
    assert box / pitch**3 == pytest.approx(2e6)
    cl = extract_centerline(world.lumen)
    assert cl.pitch_mm == pytest.approx(pitch)
    assert (len(cl.endpoints), len(cl.junctions), _loops(cl)) == (gen.truth.ends, gen.truth.junctions, 0) == (5, 1, 0)
    sc = score_against_pieces(cl, world.truth_centerline, junction_zone="overlap")
    assert sc.coverage > 0.95 and sc.mean_dev_rel <= 0.1 and sc.max_dev_rel <= 0.3
    # A lumen whose box is small keeps five voxels across its thinnest channel.
    y = trimesh.creation.cylinder(radius=2.0, height=30.0, sections=48)
    assert auto_pitch(y) == pytest.approx(thinnest_diameter(y) / 5)


def test_a_real_loop_is_kept_when_the_surface_has_a_handle(torus):
    cl = extract_centerline(torus)
    assert _loops(cl) == 1 and len(cl.endpoints) == 0


def _generated_box_maze(tmp_path, seed: int, **params):  # type: ignore[no-untyped-def]
    """A generated maze of rectangular corridors, written and loaded as a world (truth from the generator)."""
    from autonav.worldgen.maze import MazeParams, generate_maze

    gen = generate_maze(MazeParams(shape="box", **params), seed=seed)
    return gen, gen.world(tmp_path / "maze")


@pytest.mark.parametrize(
    ("seed", "params", "topology"),
    [
        # A 5 x 7 perfect maze of 7 x 7 mm corridors on a 10.1 mm grid, with junction cells side
        # by side: they must stay two junctions.
        pytest.param(
            35,
            dict(
                rows=5, cols=7, algorithm="wilson", cell_mm=10.108, width_mm=7.0, height_mm=7.0, robot_diameter_mm=5.0
            ),
            (13, 11),
            id="junction-cells-side-by-side",
        ),
        # A 3 x 5 maze of 4.4 x 4.3 mm corridors on an 8.7 mm grid: a hair left by the voxel-level
        # pruning must be pruned after the refinement.
        pytest.param(
            412,
            dict(
                rows=3,
                cols=5,
                algorithm="kruskal",
                cell_mm=8.672,
                width_mm=4.418,
                height_mm=4.252,
                robot_diameter_mm=3.0,
            ),
            (4, 2),
            id="hair-in-a-narrow-maze",
        ),
    ],
)
def test_generated_box_maze_has_the_generators_ends_and_junctions(tmp_path, seed, params, topology):
    """Ends and junctions of a generated box maze equal its generator's truth (and the count known for it)."""
    gen, world = _generated_box_maze(tmp_path, seed, **params)
    cl = extract_centerline(world.lumen)
    assert (len(cl.endpoints), len(cl.junctions)) == (gen.truth.ends, gen.truth.junctions) == topology


def test_two_t_junctions_one_cell_apart_stay_two_junctions():
    """7 x 7 mm square corridors: a bar (0,0)-(40,0) with stems down at x = 10 and up at x = 20 (10 mm apart)."""
    h = 3.5
    mesh = union(
        box_corridor((0, 0, 0), (40, 0, 0), h, 7.0),
        box_corridor((10, 0, 0), (10, -15, 0), h, 7.0),
        box_corridor((20, 0, 0), (20, 15, 0), h, 7.0),
    )
    cl = extract_centerline(mesh)
    assert (len(cl.endpoints), len(cl.junctions), _loops(cl)) == (4, 2, 0)
    jx = sorted(float(cl.graph.nodes[n]["position_mm"][0]) for n in cl.junctions)
    assert jx == pytest.approx([10.0, 20.0], abs=1.5)


def test_corridors_a_little_taller_than_wide_are_centred(tmp_path):
    """A generated 6 x 4 maze of 4.3 mm wide, 5.0 mm high corridors (its truth from the generator).

    The medial axis is a 0.7 mm vertical segment there; the ridge ascent stops anywhere on it and
    the centring between the walls must move the points to its middle.
    """
    _, world = _generated_box_maze(
        tmp_path,
        411,
        rows=6,
        cols=4,
        algorithm="kruskal",
        cell_mm=11.654,
        width_mm=4.285,
        height_mm=5.016,
        robot_diameter_mm=3.0,
    )
    cl = extract_centerline(world.lumen)
    sc = score_against_pieces(cl, world.truth_centerline, junction_zone="overlap")
    assert sc.mean_dev_rel <= 0.1 and sc.max_dev_rel <= 0.3


def _placed(mesh: trimesh.Trimesh, path: list[tuple[float, float, float]], r: np.ndarray):  # type: ignore[no-untyped-def]
    """A mesh and its true path, both turned by the rotation ``r`` (3, 3)."""
    m = trimesh.Trimesh(np.asarray(mesh.vertices) @ r.T, np.asarray(mesh.faces), process=False)
    return m, [tuple(r @ np.asarray(p)) for p in path]


def _turned(mesh: trimesh.Trimesh, pts: list[tuple[float, float, float]], deg: float, tilt: bool):  # type: ignore[no-untyped-def]
    """Turn a mesh and its true path by ``deg`` about z (and 0.7 ``deg`` about y when ``tilt``)."""
    r = trimesh.transformations.euler_matrix(0.0, math.radians(0.7 * deg) if tilt else 0.0, math.radians(deg))
    return _placed(mesh, pts, r[:3, :3])


def _u_of_corridors(wall: float, depth: float) -> tuple[trimesh.Trimesh, list[tuple[float, float, float]]]:
    """Two 40 mm runs of a 4 mm wide corridor ``wall`` apart, joined at x = 40..44; its centre path."""
    step = 4.0 + wall
    parts = [
        mf.Manifold.cube((40.0, 4.0, depth)),
        mf.Manifold.cube((40.0, 4.0, depth)).translate((0.0, step, 0.0)),
        mf.Manifold.cube((4.0, 4.0 + step, depth)).translate((40.0, 0.0, 0.0)),
    ]
    z = 0.5 * depth
    return to_mesh(mf.Manifold.batch_boolean(parts, mf.OpType.Add)), [
        (0.0, 2.0, z),
        (42.0, 2.0, z),
        (42.0, 2.0 + step, z),
        (0.0, 2.0 + step, z),
    ]


@pytest.mark.parametrize(
    "wall, deg, depth",
    [(0.2, 17.0, 4.0), (1.0, 17.0, 4.0), (0.5, 33.0, 4.0), (0.2, 33.0, 1.5)],
    ids=["0.2mm-tilted", "1.0mm-tilted", "0.5mm-tilted", "0.2mm-flat-turned"],
)
def test_corridors_either_side_of_a_wall_thinner_than_a_voxel_stay_apart(wall, deg, depth):
    # At the 0.8 mm pitch (0.3 mm for the flat one) of these corridors the voxels either side of
    # the wall touch, at faces or, seen obliquely, at edges and corners: the U came back as one
    # blob or with a junction where the runs touch.
    mesh, path = _turned(*_u_of_corridors(wall, depth), deg, tilt=depth > 2.0)
    cl = extract_centerline(mesh)
    assert cl.pitch_mm * math.sqrt(3.0) > wall
    assert (len(cl.endpoints), len(cl.junctions), _loops(cl)) == (2, 0, 0)
    pieces = [TruthPiece(a, b, 2.0, 2.0) for a, b in zip(path[:-1], path[1:], strict=True)]
    sc = score_against_pieces(cl, pieces, junction_zone="overlap")
    assert sc.mean_dev_rel <= 0.05 and sc.coverage >= 0.95
    # Along the runs beside the wall (away from the ends and the bend, where a square corridor's
    # medial axis leaves the polyline) the centerline is on the corridor's axis: within 0.15 r
    # where the walls lie along the grid, except beside a 0.2 mm wall, whose one side loses a
    # column of voxels (0.2 r; a tilted U is turned level first, slab_rotation).
    pts, _ = cl.all_points()
    run_a, run_b = np.asarray(path[0]), np.asarray(path[1])
    u = (run_b - run_a) / np.linalg.norm(run_b - run_a)
    for a in (np.asarray(path[0]), np.asarray(path[3])):
        s_ = (pts - a) @ u
        d = np.linalg.norm(pts - a - np.outer(s_, u), axis=1)
        beside = (s_ > 6.0) & (s_ < 34.0) & (d < 2.0)
        assert beside.sum() > 20 and d[beside].max() <= (0.21 if wall < 0.5 else 0.15) * 2.0


def test_a_coil_whose_turns_are_a_fifth_of_a_voxel_apart_is_one_tube():
    # A 4 mm tube on a helix of radius 12 mm rising 4.2 mm a turn: neighbouring turns' walls are
    # 0.2 mm apart at a 0.75 mm pitch. It came back as one node.
    t = np.linspace(0.0, 4.0 * math.pi, 300)
    c = np.column_stack([12.0 * np.cos(t), 12.0 * np.sin(t), 4.2 * t / (2.0 * math.pi)])
    parts = [tube(c[i], c[i + 1], 2.0) for i in range(len(c) - 1)]
    parts += [mf.Manifold.sphere(2.0, SEG).translate(tuple(p)) for p in c[1:-1:3]]
    cl = extract_centerline(union(*parts))
    assert (len(cl.endpoints), len(cl.junctions), _loops(cl)) == (2, 0, 0)
    ((_, _, data),) = cl.graph.edges(data=True)
    length = float(np.sum(np.linalg.norm(np.diff(c, axis=0), axis=1)))
    # The branch runs the helix's length less about a radius at each rounded end.
    assert 0.9 * length < data["length_mm"] <= length + 0.5


_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # the phantom's z along y
_X_UP = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # its z along x


@pytest.mark.parametrize(
    "frame, depth",
    [("y-up", 1.5), ("x-up", 1.5), ("tilted", 1.5), ("tilted", 2.5), ("z-up", 2.5)],
    ids=["y-up", "x-up", "tilted-33deg", "tilted-33deg-2.5mm-deep", "z-up-2.5mm-deep"],
)
def test_a_flat_phantom_in_any_frame_is_read_as_flat(frame, depth):
    # A flat U (4 mm wide) exported y-up or x-up came back with 24-38 ends: its medial sheet,
    # thinned in 3-D, is a comb. Tilted 33 deg out of its plane it was right but up to 0.7 r off
    # its axis, and a 2.5 mm deep one (depth / width 0.63) had a corner hair as a third end in
    # any frame, z-up included.
    r = {
        "y-up": _Y_UP,
        "x-up": _X_UP,
        "tilted": trimesh.transformations.euler_matrix(0.0, math.radians(23.0), math.radians(33.0))[:3, :3],
        "z-up": np.eye(3),
    }[frame]
    mesh, path = _placed(*_u_of_corridors(1.0, depth), r)
    lumen = prepare_lumen(mesh, "flat U")
    cl = extract_centerline(lumen)
    assert (len(cl.endpoints), len(cl.junctions), _loops(cl)) == (2, 0, 0)
    pieces = [TruthPiece(a, b, 2.0, 2.0) for a, b in zip(path[:-1], path[1:], strict=True)]
    sc = score_against_pieces(cl, pieces, junction_zone="overlap")
    assert sc.max_dev_rel <= 0.05 and sc.coverage >= 0.95
    # The graph and the geometry handed on are in the mesh's own frame.
    assert cl.geometry.lumen is lumen
    mid = 0.5 * (np.asarray(path[0]) + np.asarray(path[1]))
    assert float(cl.geometry.sdf(mid[None])[0]) > 0.0
    assert float(cl.geometry.wall_distance(mid[None])[0]) == pytest.approx(0.5 * depth, abs=0.05)
    for n in cl.endpoints:
        p = cl.graph.nodes[n]["position_mm"]
        assert min(np.linalg.norm(p - np.asarray(path[0])), np.linalg.norm(p - np.asarray(path[3]))) < 2.5
    # Planned in the mesh's frame, 3 mm in from each closed end: 39 + 5 + 39 mm along the axis.
    start, goal = (r @ np.array([3.0, y, 0.5 * depth]) for y in (2.0, 7.0))
    route = plan_route(cl, start, goal, 0.5)
    assert route.length_mm == pytest.approx(83.0, rel=0.1)


def test_a_slab_is_turned_into_the_plane_only_when_it_lies_out_of_it():
    flat = trimesh.creation.box([40.0, 10.0, 2.0])
    assert slab_rotation(flat) is None  # already in the x-y plane: never turned
    assert slab_rotation(trimesh.creation.box([40.0, 10.0, 10.0])) is None  # not flat
    # Two 60 x 60 x 2 mm chambers 10 mm apart, tilted: a slab's shape overall (14 / 60), but
    # seven channels deep, so a 3-D lumen.
    sheet = trimesh.creation.box([60.0, 60.0, 2.0])
    apart = trimesh.util.concatenate([sheet, sheet.copy().apply_translation([0.0, 0.0, 12.0])])
    apart.apply_transform(trimesh.transformations.euler_matrix(0.3, 0.5, 0.7))
    assert slab_rotation(apart) is None
    up = trimesh.Trimesh(np.asarray(flat.vertices) @ _Y_UP.T, flat.faces, process=False)
    r = slab_rotation(up)
    assert r is not None and np.array_equal(np.abs(r), np.abs(r).round())  # an exact permutation
    assert np.ptp(np.asarray(up.vertices) @ r.T, axis=0)[2] == pytest.approx(2.0, abs=1e-9)  # its depth along z
    # A tilted L of two corridors (its inertia axes run obliquely to its walls): turned so that
    # it lies in the plane with its walls along the grid, its bounding box is the L's own.
    ell = to_mesh(
        mf.Manifold.batch_boolean(
            [mf.Manifold.cube((40.0, 4.0, 1.5)), mf.Manifold.cube((4.0, 24.0, 1.5))], mf.OpType.Add
        )
    )
    tilted = ell.copy()
    tilted.apply_transform(trimesh.transformations.euler_matrix(0.3, 0.5, 0.7))
    r = slab_rotation(tilted)
    assert r is not None and np.linalg.det(r) == pytest.approx(1.0)
    assert np.sort(np.ptp(np.asarray(tilted.vertices) @ r.T, axis=0)) == pytest.approx([1.5, 24.0, 40.0], abs=1e-6)


@pytest.mark.parametrize("deg", [10.0, 59.0])
def test_a_shallow_mazes_closed_ends_stop_on_its_axis_when_it_is_turned_in_its_plane(tmp_path, deg):
    # A 3 x 3 maze of 6.3 mm wide, 2.2 mm deep corridors, turned in its plane: the tips of its
    # two closed ends ran into a corner of the end (3.4-3.9 r off, on the floor), because the tip
    # was trimmed by the 3-D radius, which stops growing half a depth from the end wall.
    params = dict(
        rows=3,
        cols=3,
        algorithm="backtracker",
        cell_mm=10.066,
        width_mm=6.274,
        height_mm=2.246,
        robot_diameter_mm=1.348,
    )
    gen, world = _generated_box_maze(tmp_path, 0, **params)
    r = trimesh.transformations.rotation_matrix(math.radians(deg), [0.0, 0.0, 1.0])[:3, :3]
    mesh, _ = _placed(world.lumen.mesh, [], r)
    cl = extract_centerline(mesh)
    assert (len(cl.endpoints), len(cl.junctions)) == (gen.truth.ends, gen.truth.junctions) == (2, 0)
    pieces = [
        TruthPiece(
            tuple(r @ np.asarray(p.start_mm)), tuple(r @ np.asarray(p.end_mm)), p.radius_start_mm, p.radius_end_mm
        )
        for p in world.truth_centerline
    ]
    sc = score_against_pieces(cl, pieces, junction_zone="overlap")
    assert sc.max_dev_rel <= 0.35  # 0.30 r unturned
    pts, _ = cl.all_points()
    assert np.ptp(pts[:, 2]) <= 0.1  # mid-depth throughout
