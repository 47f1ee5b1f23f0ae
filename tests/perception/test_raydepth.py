"""Depth from one plane in the lumen: chains along the beam, the resting depth and its variance, branches."""

from __future__ import annotations

import math

import manifold3d as mf
import numpy as np
import pytest

from autonav.errors import SettingsError
from autonav.geometry import LumenGeometry, lumen_geometry, prepare_lumen
from autonav.perception.raydepth import BranchIndex, LumenDepth, ray_chains
from autonav.planning.centerline import extract_centerline
from tests.planning.conftest import to_mesh, tube, y_junction  # noqa: F401 - the fixture

R_TUBE, R_ROBOT = 3.0, 1.0
PITCH = 0.2


def _geometry(*parts: mf.Manifold) -> LumenGeometry:
    m = parts[0] if len(parts) == 1 else mf.Manifold.batch_boolean(list(parts), mf.OpType.Add)
    return lumen_geometry(prepare_lumen(to_mesh(m), "test"), PITCH)


@pytest.fixture(scope="module")
def one_tube() -> LumenGeometry:
    """A horizontal tube along x (0..30 mm), axis at y = 0, z = 5 mm, radius 3 mm."""
    return _geometry(tube((0, 0, 5), (30, 0, 5), R_TUBE))


@pytest.fixture(scope="module")
def stacked() -> LumenGeometry:
    """Two horizontal tubes along x, one above the other (axes at z = 0 and z = 10 mm): one beam, two vessels."""
    return _geometry(tube((0, 0, 0), (30, 0, 0), R_TUBE), tube((0, 0, 10), (30, 0, 10), R_TUBE))


def _half_chord(a_mm: float) -> float:
    """Half the chain's length at a lateral offset a from the tube's axis (centres keep R_ROBOT from the wall)."""
    return math.sqrt((R_TUBE - R_ROBOT) ** 2 - a_mm**2)


@pytest.mark.parametrize("a_mm", [0.0, 0.8, 1.5])
def test_chain_ends_are_the_circle_of_feasible_centres(one_tube: LumenGeometry, a_mm: float) -> None:
    (chains,) = ray_chains(one_tube, np.array([15.0, a_mm, 20.0]), np.array([0.0, 0, -1]), 30.0, R_ROBOT)
    assert len(chains) == 1
    hc = _half_chord(a_mm)
    # The polygonal tube (48 sides) lies within 0.2 % of its radius inside the circle.
    assert chains[0].near_mm[2] == pytest.approx(5.0 + hc, abs=0.05)
    assert chains[0].far_mm[2] == pytest.approx(5.0 - hc, abs=0.05)
    assert chains[0].near_mm[:2] == pytest.approx([15.0, a_mm])


def test_no_chain_beside_the_tube_and_two_through_stacked_tubes(one_tube: LumenGeometry, stacked) -> None:
    down = np.array([0.0, 0, -1])
    assert ray_chains(one_tube, np.array([15.0, 2.5, 20.0]), down, 30.0, R_ROBOT) == [[]]
    (chains,) = ray_chains(stacked, np.array([15.0, 0.0, 20.0]), down, 40.0, R_ROBOT)
    assert [round(float(c.far_mm[2]), 1) for c in chains] == [8.0, -2.0]


def test_resting_depth_is_the_floor_and_its_sigma_follows_the_slope(one_tube: LumenGeometry) -> None:
    d = LumenDepth(one_tube, R_ROBOT, np.array([5.0, 0.0, 5.0]))
    z, s = d(15.0, 0.0, 0.1)
    assert z == pytest.approx(5.0 - (R_TUBE - R_ROBOT), abs=0.05)  # the bottom of the chain
    assert s < 0.1  # the floor is level across the axis: the in-plane error hardly moves the depth
    a, sxy = 1.2, 0.1
    z, s = d(15.0, a, sxy)
    assert z == pytest.approx(5.0 - _half_chord(a), abs=0.05)
    slope = a / _half_chord(a)  # dz/dy of the circle of feasible centres
    # Four probes at +-sigma in x and y: two see the slope, two a level line.
    assert s == pytest.approx(math.sqrt(0.5 * (slope * sxy) ** 2 + (0.1 * PITCH) ** 2), rel=0.25)


def test_the_chain_of_the_robot_is_kept_and_reset(stacked: LumenGeometry) -> None:
    upper = LumenDepth(stacked, R_ROBOT, np.array([2.0, 0.0, 10.0]))
    lower = LumenDepth(stacked, R_ROBOT, np.array([2.0, 0.0, 0.0]))
    for x in (5.0, 10.0, 20.0):  # moving along: each stays in its own vessel
        assert upper(x, 0.0)[0] == pytest.approx(8.0, abs=0.05)
        assert lower(x, 0.0)[0] == pytest.approx(-2.0, abs=0.05)
    upper._z = -2.0
    upper.reset()
    assert upper(12.0, 0.0)[0] == pytest.approx(8.0, abs=0.05)


def test_a_load_across_the_beam_leaves_the_depth_open(one_tube: LumenGeometry) -> None:
    d = LumenDepth(one_tube, R_ROBOT, np.array([5.0, 0.0, 5.0]), load_direction=np.array([0.0, 1.0, 0.0]))
    z, s = d(15.0, 0.0)
    assert z == pytest.approx(5.0, abs=0.05)
    assert s == pytest.approx(2 * _half_chord(0.0) / math.sqrt(12.0), rel=0.05)
    free = LumenDepth(one_tube, R_ROBOT, np.array([5.0, 0.0, 5.0]), load_direction=None)
    assert free(15.0, 0.0) == pytest.approx((z, s))


def test_off_the_lumen_the_depth_is_the_last_one_with_the_lumens_extent(one_tube: LumenGeometry) -> None:
    d = LumenDepth(one_tube, R_ROBOT, np.array([5.0, 0.0, 5.0]))
    z0, _ = d(15.0, 0.0)
    z, s = d(15.0, 10.0)  # far outside the tube's footprint
    assert z == z0
    assert s == pytest.approx(2 * R_TUBE / math.sqrt(12.0), rel=0.1)


def test_settings_are_validated(one_tube: LumenGeometry) -> None:
    with pytest.raises(SettingsError, match="robot_radius_mm"):
        LumenDepth(one_tube, 0.0, np.zeros(3))
    with pytest.raises(SettingsError, match="start_mm"):
        LumenDepth(one_tube, 1.0, np.array([np.nan, 0, 0]))
    with pytest.raises(SettingsError, match="parallel beam"):
        LumenDepth(one_tube, 1.0, np.zeros(3), beam=np.array([0.0, 1.0, 0.0]))


def test_branch_index_on_a_y(y_junction) -> None:  # noqa: F811 - the fixture
    cl = extract_centerline(prepare_lumen(y_junction, "y"))
    bi = BranchIndex(cl)
    trunk = bi.branch_of(np.array([10.0, 0.0, 0.0]))
    j = np.array([30.0, 0, 0])
    up = bi.branch_of(j + 20 * np.array([math.cos(math.radians(40)), math.sin(math.radians(40)), 0]))
    down = bi.branch_of(j + 20 * np.array([math.cos(math.radians(40)), -math.sin(math.radians(40)), 0]))
    assert len({trunk, up, down}) == 3 and None not in (trunk, up, down)
    assert bi.branch_of(j) is None  # inside the junction's sphere either answer is right
    jn = bi.junction_of(j)
    assert jn is not None and all(jn in bi.edges[b][:2] for b in (trunk, up, down))
    assert bi.agrees(j, up) and bi.agrees(j + [0.1, 0, 0], trunk)  # at the branch's own junction
    assert not bi.agrees(np.array([10.0, 0.0, 0.0]), up)
    assert bi.junction_of(np.array([10.0, 0.0, 0.0])) is None
    assert bi.branch_of(np.array([np.nan, 0, 0])) is None


THETA_DEG = 20.0  # the climbing tube's rise


@pytest.fixture(scope="module")
def climbing() -> LumenGeometry:
    """A tube rising at 20 degrees along +x from (0, 0, 0) for 40 mm, radius 3 mm."""
    t = math.radians(THETA_DEG)
    return _geometry(tube((0, 0, 0), (40 * math.cos(t), 0, 40 * math.sin(t)), R_TUBE))


def test_depth_on_a_climbing_tube_is_its_floor(climbing: LumenGeometry) -> None:
    t = math.radians(THETA_DEG)
    d = LumenDepth(climbing, R_ROBOT, np.array([5.0, 0.0, 5.0 * math.tan(t)]))
    rho = R_TUBE - R_ROBOT  # the centres' cylinder about the axis
    for x in (8.0, 15.0, 22.0, 30.0):  # moving up the tube
        z, s = d(x, 0.0, 0.05)
        # A vertical line meets the tilted cylinder of feasible centres rho / cos(theta) below the axis.
        assert z == pytest.approx(x * math.tan(t) - rho / math.cos(t), abs=0.06)
        assert s < 0.1  # the floor runs level across the tube: in-plane errors hardly move z


def test_the_contact_model_on_a_tilted_tube_finds_its_sloped_floor(climbing: LumenGeometry) -> None:
    from autonav.control.contact import ContactModel

    t = math.radians(THETA_DEG)
    cm = ContactModel(climbing, R_ROBOT, np.array([0.0, 0.0, -1.0]))
    rho = R_TUBE - R_ROBOT
    for x in (10.0, 20.0, 28.0):
        p = np.array([x, 0.0, x * math.tan(t) - rho / math.cos(t) + 0.02])  # resting on the floor
        c = cm.at(p)
        assert c.normal is not None
        # The bottom line's inward normal: perpendicular to the axis, tilted back by the rise (the
        # 48-sided tube's facets and edges near the bottom turn it up to 7.5 degrees sideways).
        expected = np.array([-math.sin(t), 0.0, math.cos(t)])
        assert math.degrees(math.acos(min(1.0, float(c.normal @ expected)))) < 7.6
        assert float(c.normal @ [math.cos(t), 0.0, math.sin(t)]) == pytest.approx(0.0, abs=0.01)
        assert c.support_normal == pytest.approx([0.0, 0.0, 1.0])
        assert c.gap_mm < 0.1
