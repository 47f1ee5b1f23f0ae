"""Geometry helpers against closed forms: winding number, inside distance, thinned wall samples,
the self-intersection check's candidate pairs against brute force, and the face winding repair."""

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
    wind_consistently,
    winding_number,
)
from autonav.meshcheck import _candidate_pairs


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
