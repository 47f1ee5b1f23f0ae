"""The contact model: the wall the load presses the robot onto, against walls with known normals."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from autonav.control.contact import ContactModel, WallField, load_direction
from autonav.control.robots import params_from_spec
from autonav.episode.assets import WorldAssets
from autonav.geometry import lumen_geometry, prepare_lumen
from autonav.runner import RunSettings, run_episode
from autonav.worldgen.tube import TubeParams, generate_tube


def test_the_maze_floor_everywhere_even_in_corners(worlds):
    w = worlds["maze-v1"]
    cm = WorldAssets.of(w).contact_model((0.0, 0.0, -150.0))
    pts, _ = WorldAssets.of(w).centerline.all_points()
    rng = np.random.default_rng(1)
    q = pts[rng.choice(len(pts), 150)] + np.r_[rng.normal(0, 1.0, 2), 0.0]
    q = q[w.geometry.sdf(q) > w.robot.radius_mm]  # where the bead fits, corners included
    floor_z = float(w.lumen.mesh.bounds[0][2])
    for p in q:
        c = cm.at(p)
        assert c.normal is not None and np.allclose(c.normal, [0.0, 0.0, 1.0], atol=1e-9)
        assert np.allclose(c.support_normal, c.normal)
        assert abs(float(c.wall_point_mm[2]) - floor_z) < 1e-6
        assert abs(c.gap_mm - (p[2] - floor_z - w.robot.radius_mm)) < 1e-6


def test_a_tilted_tube_and_no_load():
    # A box channel whose floor is tilted by 20 degrees about x: the support normal is the floor's.
    box = trimesh.creation.box(extents=(60.0, 10.0, 6.0))
    R = trimesh.transformations.rotation_matrix(np.radians(20.0), [1, 0, 0])
    box.apply_transform(R)
    geo = lumen_geometry(prepare_lumen(box, source="tilted box"), pitch_mm=0.4)
    down = np.array([0.0, 0.0, -1.0])
    c = ContactModel(geo, 1.0, down).at(np.array([0.0, 0.0, 0.0]))
    want = R[:3, :3] @ np.array([0.0, 0.0, 1.0])
    assert c.normal is not None and np.allclose(c.normal, want, atol=1e-6)
    assert np.allclose(c.support_normal, [0.0, 0.0, 1.0])  # the wall holds the robot against the load
    # Hugging a side wall (0.3 mm from it), the wall under the load is still the floor.
    side = ContactModel(geo, 1.0, down).at(R[:3, :3] @ np.array([0.0, 4.7, 0.0]))
    assert side.normal is not None and np.allclose(side.normal, want, atol=1e-6)
    assert ContactModel(geo, 1.0, None).at(np.zeros(3)).normal is None


def test_the_load_is_weight_plus_pull(worlds):
    w = worlds["maze-v1"]
    rb = params_from_spec(w.robot, w.fluid.viscosity_Pa_s)
    assert np.allclose(
        load_direction(rb, w.fluid.density_kg_m3, w.magnet.moment_A_m2, np.array([0, 0, -150.0])), [0, 0, -1]
    )
    # Magnet above and strong: the pull lifts the bead onto the ceiling.
    up = load_direction(rb, w.fluid.density_kg_m3, w.magnet.moment_A_m2, np.array([0, 0, 60.0]))
    assert up is not None and up[2] > 0.99


@pytest.fixture(scope="module")
def pieced_tube(tmp_path_factory):
    """A flat tube with two bends, a union of cylinder pieces (tilted faces at every joint)."""
    gen = generate_tube(TubeParams(bends=2, three_d=False, length_mm=90.0, radius_mm=2.0), 901)
    return gen.world(tmp_path_factory.mktemp("tube"))


def test_the_near_wall_field_reads_no_wall_that_is_not_there(pieced_tube):
    w = pieced_tube
    geo = WorldAssets.of(w).geometry
    r = w.robot.radius_mm
    wf = WallField(geo, r + 0.5 * geo.pitch_mm)
    pts, _ = WorldAssets.of(w).centerline.all_points()
    rng = np.random.default_rng(3)
    # Where a resting robot's centre is: a radius above the floor, anywhere across the tube.
    q = pts[rng.choice(len(pts), 400)] + np.c_[rng.normal(0, 0.4, (400, 2)), np.zeros(400)]
    q[:, 2] = -(2.0 - r) + rng.uniform(0.0, 0.3, 400)
    q = q[geo.sdf(q) > 0.3]
    _, exact, _ = trimesh.proximity.closest_point(w.lumen.mesh, q)
    field = np.array([wf(*p)[0] for p in q])
    near = exact < r + 0.5 * geo.pitch_mm
    assert near.sum() > 100
    # Never a wall nearer than the mesh's by more than a quarter voxel (the planes' margin at
    # convex edges); a tilted joint face's plane read beyond its end did by 0.26 mm here.
    assert float(np.max(exact[near] - field[near])) <= 0.25 * geo.pitch_mm
    assert float(np.median(np.abs(exact[near] - field[near]))) < 0.02


def test_the_helix_swims_through_a_tube_of_pieces(pieced_tube):
    s, _ = run_episode(pieced_tube, RunSettings(perception="truth", max_time_s=30.0))
    assert s["success"] and s["wall_penetrations"] == 0
    assert s["time_to_goal_s"] < 20.0  # at cruise speed: 86 mm at 8 mm/s, not trapped at a joint
