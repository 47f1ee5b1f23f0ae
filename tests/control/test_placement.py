"""Where the magnet rides: below the robot, or above it where the route's branch rises above the other."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonav.control.placement import choose_offset, route_joints
from autonav.geometry import prepare_lumen
from autonav.planning.centerline import extract_centerline
from autonav.planning.route import plan_route
from autonav.world import RobotSpec
from tests.planning.conftest import tube, union

ROBOT = RobotSpec("helix", 1.0, 3.0, 1.0, 5e-4, 3190.0, 1, 0.3, 0.0)
BELOW = (0.0, 0.0, -150.0)


def _fork(plane: str):
    """A trunk along x (r 3 mm) parting at x = 30 into two 30 mm branches at +-40 degrees, in the
    vertical x-z plane or the horizontal x-y plane; the upper (or +y) branch ends at END_A."""
    a = math.radians(40.0)
    up = np.array([math.cos(a), 0.0, math.sin(a)]) if plane == "vertical" else np.array([math.cos(a), math.sin(a), 0.0])
    down = up * np.array([1.0, -1.0, -1.0])
    j = np.array([30.0, 0.0, 0.0])
    mesh = union(
        tube((0, 0, 0), tuple(j), 3.0),
        tube(tuple(j), tuple(j + 30 * up), 2.5),
        tube(tuple(j), tuple(j + 30 * down), 2.5),
    )
    cl = extract_centerline(prepare_lumen(mesh, "fork"))
    return cl, np.array([4.0, 0.0, 0.0]), j + 27 * up, j + 27 * down


@pytest.mark.parametrize("plane", ["vertical", "horizontal"])
def test_the_magnet_rides_above_only_for_the_rising_branch_of_a_vertical_fork(plane) -> None:
    cl, start, end_up, end_down = _fork(plane)
    route_up = plan_route(cl, start, end_up, ROBOT).points_mm
    route_down = plan_route(cl, start, end_down, ROBOT).points_mm
    ((p, d_in, d_out, sib),) = route_joints(cl, route_up)
    assert p == pytest.approx([30.0, 0.0, 0.0], abs=1.5)
    assert d_in == pytest.approx([1.0, 0.0, 0.0], abs=0.15)
    up = choose_offset(cl, route_up, BELOW)
    down = choose_offset(cl, route_down, BELOW)
    assert down.offset_mm == BELOW and not down.above
    if plane == "horizontal":  # the floor leads into either branch: steering in x-y picks it
        assert up.offset_mm == BELOW and not up.above
    else:
        assert up.above and up.offset_mm[2] == pytest.approx(150.0)
        assert math.hypot(up.offset_mm[0], up.offset_mm[1]) == pytest.approx(30.0)
    forced = choose_offset(cl, route_down, BELOW, force_above=True)
    assert forced.above and "asked for" in forced.reason
