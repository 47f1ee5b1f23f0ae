"""Route planning: snapping, feasibility by robot size, straight moves."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from autonav.episode.metrics import lateral_errors
from autonav.errors import InfeasibleRouteError, NoRouteError, PointOutsideLumenError
from autonav.planning.centerline import extract_centerline
from autonav.planning.route import RouteSettings, plan_route, straight_moves


@pytest.fixture(scope="module")
def branch(worlds):
    w = worlds["branch-v1"]
    return w, extract_centerline(w.lumen)


@pytest.fixture(scope="module")
def maze(worlds):
    w = worlds["maze-v1"]
    return w, extract_centerline(w.lumen)


def test_helix_reaches_the_branches_it_fits(branch):
    w, cl = branch
    for name in ("END_B2", "END_B3"):
        r = plan_route(cl, w.start.position_mm, w.goal(name).position_mm, w.robot)
        assert np.allclose(r.points_mm[0], w.start.position_mm) and np.allclose(
            r.points_mm[-1], w.goal(name).position_mm
        )
        assert r.min_radius_mm >= w.robot.radius_mm + r.margin_mm
        # Main channel (60 mm, minus the 5 mm start offset) + branch to 4 mm before its end;
        # the medial axis passes the fork's inscribed sphere, ~4 mm downstream: up to 2.5 mm more.
        assert 111.0 - 0.5 <= r.length_mm <= 111.0 + 2.5


def test_helix_refused_the_1mm_branch_at_a_definite_point(branch):
    w, cl = branch
    with pytest.raises(InfeasibleRouteError) as e:
        plan_route(cl, w.start.position_mm, w.goal("END_B1").position_mm, w.robot)
    need = w.robot.radius_mm + 0.1
    assert e.value.required_radius_mm == pytest.approx(need)
    assert e.value.robot_radius_mm == w.robot.radius_mm
    assert e.value.radius_mm < need
    assert "does not fit" in str(e.value)
    # The cone narrows 3 -> 0.5 mm over 60 mm: radius == need at s = (3 - need) / 2.5 * 60.
    b1 = w.truth_centerline[1]
    j, tip = np.array(b1.start_mm), np.array(b1.end_mm)
    s = (3.0 - need) / 2.5 * 60.0
    expect = j + s * (tip - j) / np.linalg.norm(tip - j)
    assert np.linalg.norm(np.array(e.value.blocked_at_mm) - expect) < 1.0


def test_smaller_robot_fits_the_1mm_branch(branch):
    w, cl = branch
    r = plan_route(cl, w.start.position_mm, w.goal("END_B1").position_mm, 0.3)
    assert r.min_radius_mm >= 0.4


def test_maze_route_is_the_solution_in_seven_straight_moves(maze):
    w, cl = maze
    r = plan_route(cl, w.start.position_mm, w.goals[0].position_mm, w.robot)
    assert r.n_moves == 7
    # Unique solution: 36 + 24 + 24 + 24 + 48 + 36 + 24 mm between the grid points.
    assert r.length_mm == pytest.approx(216.0, rel=0.03)
    clearance = w.robot.radius_mm + r.margin_mm
    for a, b in zip(r.moves_mm[:-1], r.moves_mm[1:], strict=True):
        t = np.linspace(0, 1, 200)[:, None]
        seg = a + t * (b - a)
        assert cl.geometry.signed_distance(seg).min() >= clearance - 0.05
        assert w.lumen.mesh.contains(seg).all()
    # Every waypoint is at a corner of the solution (grid pitch 12 mm): the middle of the
    # corner, where the two corridors' centre lines cross, not cut across from wall to wall.
    corners = np.array([[0, 0], [3, 0], [3, 2], [1, 2], [1, 4], [5, 4], [5, 1], [7, 1]]) * 12.0
    for m, c in zip(r.moves_mm, corners, strict=True):
        assert np.linalg.norm(m[:2] - c) < 0.5


def test_straight_moves_run_down_the_middle_of_the_corridors(maze):
    w, cl = maze
    r = plan_route(cl, w.start.position_mm, w.goals[0].position_mm, w.robot)
    tol = RouteSettings().move_tolerance_mm
    corridor_half_width = 3.5
    off = []
    for a, b in zip(r.moves_mm[:-1], r.moves_mm[1:], strict=True):
        L = float(np.linalg.norm(b - a))
        for t in np.linspace(0.0, 1.0, 60):
            p = a + t * (b - a)
            if min(t * L, (1 - t) * L) > 1.5 * corridor_half_width:  # away from the corners
                off.append(lateral_errors(r, p)[0])
    assert len(off) > 200
    # Within the tolerance of the centerline (the centerline's own detours toward the side
    # branches at junctions, about a millimetre, are passed straight).
    assert np.median(off) < 0.05 and np.percentile(off, 90) <= tol + 0.05


def test_moves_down_the_middle_never_cost_an_extra_move(branch):
    w, cl = branch
    r = plan_route(cl, w.start.position_mm, w.goal("END_B3").position_mm, w.robot)
    need = w.robot.radius_mm + r.margin_mm
    wall_to_wall = straight_moves(cl, r.points_mm, need, RouteSettings().check_step_mm, math.inf)
    # The bend into branch 3 is a curve, not a corner: centred moves would take four; the
    # route keeps the two wall-to-wall ones.
    assert r.n_moves == len(wall_to_wall) - 1 == 2


def test_route_fields_are_consistent(maze):
    w, cl = maze
    r = plan_route(cl, w.start.position_mm, w.goals[0].position_mm, w.robot)
    assert np.all(np.diff(r.arc_length_mm) > 0)
    assert np.allclose(np.linalg.norm(r.tangent, axis=1), 1.0)
    straight = (r.arc_length_mm > 5) & (r.arc_length_mm < 18)  # first corridor, before the T at x = 24 mm
    assert np.all(r.curvature_per_mm[straight] < 0.02)
    assert r.curvature_per_mm.max() > 0.2  # the corners
    assert not r.points_mm.flags.writeable


def test_point_outside_is_refused_with_distance(maze):
    w, cl = maze
    with pytest.raises(PointOutsideLumenError) as e:
        plan_route(cl, (6.0, 6.0, 0.0), w.goals[0].position_mm, w.robot)
    assert e.value.distance_mm == pytest.approx(2.5, abs=0.05)


def test_disconnected_lumens_have_no_route(straight_tube):
    other = straight_tube.copy()
    other.apply_translation([0, 20, 0])
    cl = extract_centerline(trimesh.util.concatenate([straight_tube, other]))
    with pytest.raises(NoRouteError):
        plan_route(cl, (20, 0, 0), (20, 20, 0), 0.5)


def test_goal_on_the_same_branch_goes_backwards(worlds):
    w = worlds["straight-v1"]
    cl = extract_centerline(w.lumen)
    r = plan_route(cl, (100, 0, 0), (50, 0, 0), w.robot)
    assert r.length_mm == pytest.approx(50.0, abs=0.5)
    assert r.tangent[len(r.tangent) // 2][0] < -0.99


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "autonav", *args], capture_output=True, text=True, timeout=300)


def test_cli_plan_exit_codes_and_json():
    ok = run("plan", "branch-v1", "--start", "START", "--goal", "END_B3", "--json")
    assert ok.returncode == 0, ok.stderr
    out = json.loads(ok.stdout)
    assert {"feasible", "length_mm", "points_mm", "radius_mm", "moves_mm", "reason"} <= set(out)
    assert out["feasible"] is True and len(out["points_mm"]) == len(out["radius_mm"])
    no = run("plan", "branch-v1", "--start", "START", "--goal", "END_B1", "--json")
    assert no.returncode == 3
    out = json.loads(no.stdout)
    assert out["feasible"] is False and "does not fit" in out["reason"]
    bad = run("plan", "branch-v1", "--start", "START", "--goal", "500,0,0")
    assert bad.returncode == 2 and "outside the lumen" in bad.stderr
    bad = run("plan", "branch-v1", "--start", "nowhere", "--goal", "END_B2")
    assert bad.returncode == 2 and "no point named 'nowhere'" in bad.stderr


def test_cli_plan_on_a_bare_mesh(tmp_path, straight_tube):
    path = tmp_path / "tube.stl"
    straight_tube.export(path)
    r = run("plan", str(path), "--start", "5,0,0", "--goal", "35,0,0", "--robot-diameter", "1", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["length_mm"] == pytest.approx(30.0, abs=0.3)
    r = run("plan", str(path), "--start", "5,0,0", "--goal", "35,0,0", "--robot-diameter", "5", "--json")
    assert r.returncode == 3


def test_cli_centerline_json_shape(tmp_path):
    r = run("centerline", "maze-v1", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert {"nodes", "edges", "seconds"} <= set(out)
    assert {"id", "position_mm", "radius_mm", "degree"} <= set(out["nodes"][0])
    assert {"u", "v", "length_mm", "min_radius_mm", "points_mm", "radius_mm"} <= set(out["edges"][0])
    ends = sum(1 for n in out["nodes"] if n["degree"] == 1)
    assert ends == 9
    html = tmp_path / "cl.html"
    r = run("centerline", "branch-v1", "--html", str(html))
    assert r.returncode == 0 and html.stat().st_size > 100_000
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"not a mesh at all")
    r = run("centerline", str(bad))
    assert r.returncode == 2 and r.stderr.count("\n") == 1


@pytest.fixture(scope="module")
def wide_tube():
    """A horizontal tube along x (0..40 mm), axis at z = 0, radius 4 mm: wide beside a 1 mm robot."""
    from tests.planning.conftest import to_mesh, tube

    return extract_centerline(to_mesh(tube((0, 0, 0), (40, 0, 0), 4.0)))


def test_a_start_on_the_floor_joins_the_centerline_ahead_not_straight_up(wide_tube):
    floor = np.array([8.0, 0.0, -2.9])  # a robot of radius 1 mm resting on the floor, 2.9 mm below the axis
    r = plan_route(wide_tube, floor, np.array([32.0, 0.0, 0.0]), 1.0)
    # The first stretch climbs to the axis at about 27 degrees, never along the wall's normal.
    k = int(np.searchsorted(r.arc_length_mm, 2.0))
    rise = r.points_mm[k] - floor
    assert math.degrees(math.atan2(rise[2], rise[0])) == pytest.approx(26.6, abs=4.0)
    assert r.points_mm[:, 0].min() >= floor[0] - 1e-6  # no step back to the point straight above
    # and it reaches the axis 2 x 2.9 mm farther on, then follows it.
    ahead = r.points_mm[r.points_mm[:, 0] > floor[0] + 2 * 2.9 + 0.5]
    assert np.abs(ahead[:-1, 1:]).max() < 0.15
    # The goal end, off the axis too, is left gently the same way.
    r2 = plan_route(wide_tube, np.array([8.0, 0.0, 0.0]), np.array([32.0, 0.0, -2.9]), 1.0)
    fall = r2.points_mm[-1] - r2.points_mm[int(np.searchsorted(r2.arc_length_mm, r2.length_mm - 2.0))]
    assert math.degrees(math.atan2(-fall[2], fall[0])) == pytest.approx(26.6, abs=4.0)


def test_a_start_on_the_centerline_keeps_its_join(wide_tube):
    r = plan_route(wide_tube, np.array([8.0, 0.0, 0.0]), np.array([32.0, 0.0, 0.0]), 1.0)
    assert np.abs(r.points_mm[:, 1:]).max() < 0.15
    assert r.length_mm == pytest.approx(24.0, abs=0.3)


@pytest.fixture(scope="module")
def side_branch():
    """A trunk along x (0..80 mm, radius 3) and a branch (radius 2.5) leaving it at x = 40 mm, 30 degrees to -y."""
    from tests.planning.conftest import tube, union

    j = np.array([40.0, 0.0, 0.0])
    end = j + 30.0 * np.array([math.cos(math.radians(-30.0)), math.sin(math.radians(-30.0)), 0.0])
    mesh = union(tube((0, 0, 0), (80, 0, 0), 3.0), tube(j, end, 2.5))
    return extract_centerline(mesh), j, end


def _axis_distance(p, polyline):
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return float(np.linalg.norm(a + t[:, None] * ab - p, axis=1).min())


def test_the_way_through_a_junction_is_straight(side_branch):
    cl, j, end = side_branch
    start = np.array([5.0, 0.0, 0.0])
    into = end - 2.0 * (end - j) / np.linalg.norm(end - j)
    r = plan_route(cl, start, into, 0.75)
    # Along the two axes, never down to the junction's node and back: the branches' polylines
    # meet at the centre of its inscribed sphere, off the axis of a branch leaving at an angle.
    dev = [_axis_distance(p, np.array([start, j, into])) for p in r.points_mm]
    assert max(dev) <= 0.6
    # The heading turns by the lumen's 30 degrees, not by more than 90 at a dip.
    arc, T = r.arc_length_mm, r.tangent
    for s in np.arange(2.0, r.length_mm - 2.0, 0.5):
        a, b = (T[int(np.searchsorted(arc, x))] for x in (s - 2.0, s + 2.0))
        assert math.degrees(math.acos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))) <= 40.0
    # Straight on past the side branch, the route does not bulge toward it.
    on = plan_route(cl, start, np.array([75.0, 0.0, 0.0]), 0.75)
    assert np.abs(on.points_mm[:, 1]).max() <= 0.2
    assert r.min_radius_mm >= 0.75 + r.margin_mm and on.min_radius_mm >= 0.75 + on.margin_mm


def test_a_joint_node_reaches_the_trunk_axis_at_a_coarse_pitch():
    # At a 1 mm pitch the side branch's junction cluster lies on the branch's ridge, 1.9 mm off
    # the trunk's axis; the exact-distance ascent alone stalled there (1.8 mm off, its sphere
    # 2.1 mm against the joint's 3 mm) and the route turned 2.4 mm late.
    from autonav.planning.centerline import CenterlineSettings
    from tests.planning.conftest import tube, union

    j = np.array([40.0, 0.0, 0.0])
    end = j + 30.0 * np.array([math.cos(math.radians(-30.0)), math.sin(math.radians(-30.0)), 0.0])
    mesh = union(tube((0, 0, 0), (80, 0, 0), 3.0), tube(j, end, 2.5))
    cl = extract_centerline(mesh, CenterlineSettings(pitch_mm=1.0))
    (n,) = cl.junctions
    node = cl.graph.nodes[n]
    assert abs(node["position_mm"][1]) <= 0.3 and abs(node["position_mm"][2]) <= 0.3
    assert node["radius_mm"] >= 2.9  # the trunk's 3 mm, not a sphere squeezed toward the branch
    start, into = np.array([5.0, 0.0, 0.0]), end - 2.0 * (end - j) / np.linalg.norm(end - j)
    r = plan_route(cl, start, into, 0.75)
    assert max(_axis_distance(p, np.array([start, j, into])) for p in r.points_mm) <= 0.6
