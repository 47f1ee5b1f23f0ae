"""The simulator: determinism, confinement, step-out, walls, reversal, limits, teleop."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autonav.control.contact import WallField
from autonav.control.magnetics import magnet_axis_for_field_axis
from autonav.errors import SettingsError
from autonav.geometry import LumenMesh, lumen_geometry
from autonav.messages import MagnetCommand
from autonav.sim.simulator import SimSettings, Simulator
from autonav.world import FluidSpec


def follow_cmd(state, field_axis, f_hz, offset=(0.0, 0.0, -120.0)):
    p = state.robot_position_mm
    mpos = p + np.asarray(offset)
    na = magnet_axis_for_field_axis((p - mpos) * 1e-3, np.asarray(field_axis, float))
    return MagnetCommand(mpos, np.asarray(na), f_hz, state.time_s)


def run(sim, seconds, field_axis=(1.0, 0, 0), f_hz=20.0, seed=0):
    s = sim.reset(seed=seed)
    traj = [s.robot_position_mm]
    for _ in range(int(round(seconds / sim.settings.step_s))):
        s = sim.step(follow_cmd(s, field_axis, f_hz)).state
        traj.append(s.robot_position_mm)
    return np.array(traj)


def test_same_seed_same_run_different_seed_differs(worlds):
    w = worlds["branch-v1"]
    cfg = SimSettings(noise_mm_per_sqrt_s=0.05, start_jitter_mm=0.3)
    a = run(Simulator(w, cfg), 10.0, seed=11)
    b = run(Simulator(w, cfg), 10.0, seed=11)
    c = run(Simulator(w, cfg), 10.0, seed=12)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a[-1][0] - a[0][0] > 30  # it really swam


def test_reversal_with_negative_frequency(worlds):
    sim = Simulator(worlds["straight-v1"], SimSettings(noise_mm_per_sqrt_s=0.0))
    s = sim.reset(seed=0)
    for _ in range(60):
        s = sim.step(follow_cmd(s, (1.0, 0, 0), 20.0)).state
    x1 = s.robot_position_mm[0]
    axis_before = s.arm.axis.copy()
    for _ in range(60):
        s = sim.step(follow_cmd(s, (1.0, 0, 0), -20.0)).state
    assert x1 > 12 + 10 and s.robot_position_mm[0] < x1 - 10
    assert float(axis_before @ s.arm.axis) > 0.99  # no 180-degree axis flip


def _steady_speed(sim, f_hz):
    s = sim.reset(seed=0)
    xs = []
    for k in range(90):  # the arm turns the axis and the robot settles on the floor first
        s = sim.step(follow_cmd(s, (1.0, 0, 0), f_hz)).state
        if k >= 50:
            xs.append(s.robot_position_mm[0])
    return (xs[-1] - xs[0]) / (sim.settings.step_s * (len(xs) - 1)), s.step_out_hz


def test_step_out_curve_in_glycerol(worlds):
    w = dataclasses.replace(worlds["straight-v1"], fluid=FluidSpec(viscosity_Pa_s=1.0, density_kg_m3=1260.0))
    sim = Simulator(w, SimSettings(noise_mm_per_sqrt_s=0.0))
    f_so = _steady_speed(sim, 1.0)[1]
    assert 5 < f_so < 60  # glycerol brings step-out below the 100 Hz motor limit
    fs = [0.25 * f_so, 0.5 * f_so, 0.9 * f_so, 1.5 * f_so, 2.5 * f_so]
    v = [_steady_speed(sim, f)[0] for f in fs]
    k_v = w.robot.mm_per_rev
    assert v[0] == pytest.approx(k_v * fs[0], rel=0.1) and v[1] == pytest.approx(k_v * fs[1], rel=0.1)
    assert v[2] > v[1] > v[0]  # linear below step-out
    assert v[3] < v[2] and v[4] < v[3]  # falls above it
    assert v[4] == pytest.approx(k_v * (fs[4] - np.sqrt(fs[4] ** 2 - f_so**2)), rel=0.2)


def test_bead_stops_at_the_wall(worlds):
    w = worlds["maze-v1"]
    sim = Simulator(w, SimSettings(noise_mm_per_sqrt_s=0.0))
    s = sim.reset(seed=0)
    cmd = MagnetCommand(np.array([-103.5, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 0.0)  # static magnet left of START
    for _ in range(150):
        r = sim.step(cmd)
    s = r.state
    # The corridor's end wall is at x = -3.5 mm: the 5 mm bead stops with its surface on it
    # (x = -1.0), or up to half a voxel short in the floor-wall corner, where the trilinear
    # SDF is conservative.
    assert -1.05 <= s.robot_position_mm[0] <= -1.0 + 0.5 * w.geometry.pitch_mm
    assert s.wall_contact and s.speed_mm_s < 0.5
    assert w.geometry.signed_distance(s.robot_position_mm[None])[0] >= 2.5 - 0.05


def test_clipped_commands_are_reported(worlds):
    w = worlds["maze-v1"]
    sim = Simulator(w)
    s = sim.reset(seed=0)
    far = MagnetCommand(s.arm.position_mm + [300.0, 0, 0], np.array([1.0, 0, 0]), 250.0)
    r = sim.step(far)
    kinds = {c.what for c in r.clips}
    assert {"speed_mm_s", "axis_rate_rad_s", "frequency_hz"} <= kinds
    inside = MagnetCommand(np.array([40.0, 35.0, 0.0]), np.array([0, 0, 1.0]), 0.0)  # inside the phantom
    r = sim.step(inside)
    assert any("workspace" in c.what for c in r.clips)
    assert sim.limits.keepout_distance(r.state.arm.position_mm) >= sim.limits.min_distance_mm - 1e-6


def test_terminated_and_truncated(worlds):
    w = worlds["straight-v1"]
    # The 12 mm channel lets the 3 mm helix ride the wall up to 4.5 mm off the axis.
    sim = Simulator(w, SimSettings(goal_mm=(20.0, 0.0, 0.0), goal_tolerance_mm=5.0, max_time_s=30.0))
    s = sim.reset(seed=0)
    for _ in range(600):
        r = sim.step(follow_cmd(s, (1.0, 0, 0), 20.0))
        s = r.state
        if r.terminated:
            break
    assert r.terminated and not r.truncated and "goal reached" in r.events
    sim = Simulator(w, SimSettings(max_time_s=0.5))
    s = sim.reset(seed=0)
    for _ in range(20):
        r = sim.step(follow_cmd(s, (1.0, 0, 0), 0.0))
    assert r.truncated and not r.terminated


def test_step_before_reset_and_bad_settings(worlds):
    sim = Simulator(worlds["straight-v1"])
    with pytest.raises(RuntimeError, match="reset"):
        sim.step(MagnetCommand(np.zeros(3), np.array([0, 0, 1.0]), 0.0))
    with pytest.raises(SettingsError):
        SimSettings(dt_s=0.5)
    with pytest.raises(SettingsError):
        SimSettings(field_model="magic")


@pytest.mark.parametrize("wid", ["maze-v1", "branch-v1"])
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_robot_never_leaves_the_lumen(worlds, wid, data):
    w = worlds[wid]
    sim = Simulator(w, SimSettings(noise_mm_per_sqrt_s=0.2))
    s = sim.reset(seed=data.draw(st.integers(0, 10_000)))
    r_robot = w.robot.radius_mm
    start_clear = float(w.geometry.signed_distance(s.robot_position_mm[None])[0])
    floats = st.floats(-1.0, 1.0, allow_nan=False)
    for _ in range(25):
        d = np.array([data.draw(floats), data.draw(floats), data.draw(floats)])
        d = d / (np.linalg.norm(d) + 1e-9)
        dist = data.draw(st.floats(40.0, 250.0))
        ax = np.array([data.draw(floats), data.draw(floats), data.draw(floats)]) + [0, 0, 1e-3]
        cmd = MagnetCommand(s.robot_position_mm + dist * d, ax / np.linalg.norm(ax), data.draw(st.floats(-100, 100)))
        s = sim.step(cmd).state
        p = s.robot_position_mm[None]
        assert w.lumen.mesh.contains(p)[0]
        assert w.geometry.signed_distance(p)[0] >= min(r_robot, start_clear) - 0.1


def test_teleop_cli_writes_the_trajectory(tmp_path):
    script = tmp_path / "moves.toml"
    script.write_text(
        "[[moves]]\nduration_s = 3.0\noffset_mm = [0, 0, -120]\nfield_axis = [1, 0, 0]\nfrequency_hz = 20.0\n"
    )
    out = tmp_path / "traj.csv"
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "sim", "branch-v1", "--script", str(script), "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    rows = out.read_text().splitlines()
    assert rows[0].startswith("time_s,robot_x_mm,robot_y_mm,robot_z_mm")
    assert len(rows) == 2 + 90  # header, the reset state, 90 control steps
    assert summary["final_position_mm"][0] > 5.0 + 8.0  # the arm first needs ~1 s to turn the axis
    script.write_text("[[moves]]\nduration_s = -1\n")
    r = subprocess.run(
        [sys.executable, "-m", "autonav", "sim", "branch-v1", "--script", str(script), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2 and "[moves[0].duration_s]" in r.stderr


def test_background_flow_carries_the_robot_downstream(worlds):
    w = worlds["straight-v1"]
    sim = Simulator(
        w, SimSettings(noise_mm_per_sqrt_s=0.0, flow_mean_mm_s=2.0, flow_pulse_hz=1.0, flow_pulse_amplitude=0.5)
    )
    s = sim.reset(seed=0)
    x0 = s.robot_position_mm[0]
    hold = MagnetCommand(s.arm.position_mm, s.arm.axis, 0.0)  # magnet still: only the flow moves it
    for _ in range(90):
        s = sim.step(hold).state
    dx = s.robot_position_mm[0] - x0
    # Poiseuille: at most twice the mean on the axis, less off-axis; 3 s of flow.
    assert 0.3 < dx <= 2 * 2.0 * 1.5 * 3.0


def _l_prism(height_mm: float = 6.0):
    """An L-shaped channel (two 8 mm arms, 20 mm long): flat walls, concave corners, one convex edge."""
    corners = [(0, 0), (20, 0), (20, 8), (8, 8), (8, 20), (0, 20)]
    n = len(corners)
    v = [(x, y, 0.0) for x, y in corners] + [(x, y, height_mm) for x, y in corners]
    caps = [(0, 1, 2), (0, 2, 3), (0, 3, 4), (0, 4, 5)]
    f = [(a, c, b) for a, b, c in caps] + [(a + n, b + n, c + n) for a, b, c in caps]
    for i in range(n):
        j = (i + 1) % n
        f += [(i, j, j + n), (i, j + n, i + n)]
    return trimesh.Trimesh(np.array(v, float), np.array(f), process=False), corners


def _l_distance(q, corners, height_mm):
    d = min(q[2], height_mm - q[2])
    for i, a in enumerate(corners):
        a = np.asarray(a, float)
        b = np.asarray(corners[(i + 1) % len(corners)], float)
        t = np.clip(np.dot(q[:2] - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        d = min(d, float(np.linalg.norm(q[:2] - (a + t * (b - a)))))
    return d


def test_wall_distance_is_exact_at_walls_and_corners_and_safe_at_edges():
    mesh, corners = _l_prism()
    assert mesh.is_watertight and mesh.volume > 0
    geo = lumen_geometry(LumenMesh(mesh, (), np.zeros((0, 3)), "L prism"), pitch_mm=0.5)
    walls = WallField(geo, near_mm=2.5)
    rng = np.random.default_rng(0)
    on_faces, at_edge, close = [], [], []
    while len(on_faces) + len(at_edge) + len(close) < 3000:
        q = rng.uniform([0, 0, 0], [20, 20, 6])
        if q[0] > 8 and q[1] > 8:
            continue  # outside the L
        t = _l_distance(q, corners, 6.0)
        if not 0.3 < t < 2.0:
            continue
        err = walls(*q)[0] - t
        if t < 0.9:  # a corner of the voxel may be outside: then the nearest wall sample
            close.append(err)
        elif np.hypot(q[0] - 8, q[1] - 8) < t + 1.0:  # near the convex edge at (8, 8)
            at_edge.append(err)
        else:
            on_faces.append(err)
    on_faces, at_edge, close = map(np.array, (on_faces, at_edge, close))
    assert len(at_edge) > 20 and len(close) > 100
    assert np.abs(on_faces).max() < 1e-4  # flat walls and concave corners (floor meets wall): exact
    assert at_edge.max() < 1e-4 and at_edge.min() > -0.5  # convex edge: never farther than truth
    # Within the 0.5 mm sample spacing's error (samples lie on the wall: never nearer than it).
    assert close.max() < 0.15 and close.min() > -0.5


def test_flow_runs_downstream_from_the_start_on_every_branch(worlds):
    """The aorta's flow runs from the inlet (y = 171 mm) down the trunk and both iliacs (towards -y);
    it followed each polyline's own point order before, upstream on some branches."""
    from autonav.episode.assets import centerline_for
    from autonav.sim.simulator import _flow_field

    w = worlds["aorta-v1"]
    cl = centerline_for(w)
    _, pts, _, tang = _flow_field(w, cl)
    start = np.asarray(w.start.position_mm, float)
    for _, _, d in cl.graph.edges(data=True):
        p = np.asarray(d["points_mm"], float)
        near, far = (p[0], p[-1]) if np.linalg.norm(p[-1] - start) > np.linalg.norm(p[0] - start) else (p[-1], p[0])
        i = [int(np.argmin(np.linalg.norm(pts - q, axis=1))) for q in p[len(p) // 4 : 3 * len(p) // 4]]
        along = far - near
        # Every branch of the aorta leads away from the inlet: its flow points from its near end to its far end.
        assert np.mean(tang[i] @ along > 0) > 0.95
        assert np.mean(tang[i][:, 1] < 0) > 0.9  # and down the body, towards the iliacs
