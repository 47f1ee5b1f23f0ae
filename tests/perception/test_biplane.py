"""Biplane fluoroscopy: the lateral world and camera, the depth from the lateral plane, the spec."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from autonav.episode.builder import build_episode
from autonav.episode.spec import EpisodeSpec, PerceptionSpec
from autonav.errors import SettingsError
from autonav.perception.biplane import R_LATERAL_TWIN, LateralDepth, lateral_view
from autonav.runner import RunSettings
from autonav.sim.xray import XRayCamera


@pytest.mark.parametrize("axis", ["x", "y"])
def test_the_lateral_turn_is_a_rotation_and_its_image_sees_depth(axis: str) -> None:
    R = R_LATERAL_TWIN[axis]
    assert np.linalg.det(R) == pytest.approx(1.0)
    assert R @ R.T == pytest.approx(np.eye(3))
    beam = np.eye(3)["xy".index(axis)]
    assert R @ beam == pytest.approx([0.0, 0.0, 1.0])  # the beam (-z') runs along minus that axis
    assert R @ np.array([0.0, 0.0, 1.0]) == pytest.approx([0.0, -1.0, 0.0])  # up is -y': depth = -y'


@pytest.mark.parametrize("axis", [None, "y"])
def test_the_lateral_world_is_turned_and_its_camera_sees_the_depth(worlds, axis: str | None) -> None:
    w = worlds["aorta-v1"]
    view = lateral_view(w, axis)
    assert view.beam_axis == (axis or "x")  # the aorta runs along y: by default the beam goes across it, along x
    lw = view.world
    p = np.array(w.start.position_mm, float)
    assert view.from_lateral(view.to_lateral(p)) == pytest.approx(p)
    assert lw.start.position_mm == pytest.approx(view.to_lateral(p))
    assert np.asarray(lw.lumen.mesh.vertices) == pytest.approx(view.to_lateral(np.asarray(w.lumen.mesh.vertices)))
    cam = XRayCamera(lw)
    f = cam.render(0.0, 0, view.to_lateral(p), view.to_lateral(np.array([0.0, -1.0, 0])))
    # The lateral image's twin plane is (x', y') of the turned world: y' is minus the depth.
    x, y = cam.cal.image_to_twin(np.asarray(f.truth_center_px)[None])[0]
    assert -y == pytest.approx(p[2], abs=1e-6)
    assert x == pytest.approx(view.to_lateral(p)[0], abs=1e-6)
    # The lateral detector frames the whole lumen.
    lo, hi = lw.lumen.mesh.bounds
    uv = cam.cal.twin_to_image(np.array([[lo[0], lo[1]], [hi[0], hi[1]]]))
    width, height = lw.imaging.image_size_px
    assert np.all(uv >= 0) and np.all(uv[:, 0] < width) and np.all(uv[:, 1] < height)


class _Floor:
    """A fallback depth prior: the floor at z = 0, and one chain of centres from z = 0 to 4 mm."""

    def __init__(self) -> None:
        self.resets = 0

    def __call__(self, x_mm: float, y_mm: float, sigma_xy_mm: float = 0.0) -> tuple[float, float]:
        return 0.0, 0.05

    def chains(self, x_mm: float, y_mm: float) -> list:
        return [SimpleNamespace(near_mm=np.array([x_mm, y_mm, 4.0]), far_mm=np.array([x_mm, y_mm, 0.0]))]

    def reset(self) -> None:
        self.resets += 1


def test_lateral_depth_is_used_while_fresh_kept_in_the_lumen_and_falls_back() -> None:
    floor = _Floor()
    d = LateralDepth(floor, max_age_s=0.5)
    assert d(1.0, 2.0) == (0.0, 0.05)  # nothing seen yet: the prior
    d.observe(1.0, 2.5, 0.03)
    assert d(1.0, 2.0) == pytest.approx((2.5, 0.03))
    d.observe(1.2, 9.0, 0.03)  # above the chain's top: kept to the lumen
    assert d(1.0, 2.0)[0] == pytest.approx(4.0)
    d.observe(1.5, None)  # the lateral view lost the robot: its last depth while fresh
    assert d(1.0, 2.0)[0] == pytest.approx(4.0)
    d.observe(1.8, None)  # 0.6 s after it was last seen: the prior again
    assert d(1.0, 2.0) == (0.0, 0.05)
    d.reset()
    assert floor.resets == 1 and d(1.0, 2.0) == (0.0, 0.05)
    with pytest.raises(SettingsError, match="max_age_s"):
        LateralDepth(floor, max_age_s=0.0)


def _pair(ep, p_mm: np.ndarray, heading: np.ndarray, t_s: float, k: int):
    import dataclasses

    f = ep.camera.render(t_s, k, p_mm, heading)
    turn = ep.lateral.to_lateral if ep.lateral is not None else None
    lat = ep.lateral_camera.render(t_s, k, turn(p_mm), turn(heading)) if turn and ep.lateral_camera else None
    return dataclasses.replace(f, lateral=lat)


@pytest.mark.parametrize("lift_mm", [0.0, 3.0])
def test_biplane_sees_a_robot_off_the_floor_where_one_plane_puts_it_on_the_floor(worlds, lift_mm: float) -> None:
    """A robot held still at the aorta's centre line (not resting on the floor, as the
    single-plane lumen prior assumes) and on the floor: the lateral plane gives its depth."""
    w = worlds["aorta-v1"]
    start = np.array(w.start.position_mm, float)
    heading = np.array([0.0, -1.0, 0.0])
    depths = {}
    for planes in (1, 2):
        ep = build_episode(RunSettings(planes=planes, auto_calibrate=False).spec(w.id), world=w)
        geo = w.geometry
        # The floor under the start (the lowest centre that keeps the robot's radius from the wall).
        zs = np.linspace(start[2] - 10.0, start[2] + 10.0, 401)
        pts = np.column_stack([np.full_like(zs, start[0]), np.full_like(zs, start[1]), zs])
        ok = geo.signed_distance(pts) >= w.robot.radius_mm + 0.05  # positive inside
        z_floor, z_top = float(zs[ok].min()), float(zs[ok].max())
        p = np.array([start[0], start[1], min(z_floor + lift_mm, z_top)])
        loc = ep.localizer
        est = None
        for k in range(8):
            est = loc.step(_pair(ep, p, heading, k / 15.0, k)).estimate
        assert est is not None and est.valid
        depths[planes] = (float(est.position_mm[2]), float(p[2]), math.sqrt(float(est.covariance_mm2[2, 2])))
    z1, truth, _ = depths[1]
    z2, _, s2 = depths[2]
    assert abs(z2 - truth) < 0.2 and s2 < 0.2  # biplane: the depth itself, with a tight sigma
    if lift_mm == 0.0:
        assert abs(z1 - truth) < 0.3  # on the floor, the single-plane prior is right too
    else:
        assert abs(z1 - truth) > 2.0  # off it, the single plane puts it on the floor


def test_planes_are_validated_and_single_plane_specs_keep_their_ids() -> None:
    with pytest.raises(SettingsError, match="planes"):
        PerceptionSpec(planes=3)
    with pytest.raises(SettingsError, match="planes"):
        RunSettings(planes=0)
    s1 = RunSettings(seed=3).spec("maze-v1")
    s2 = RunSettings(seed=3, planes=2).spec("maze-v1")
    assert s1.id == "30f18f7b59501ded"  # its id before `planes` existed: stored benchmark runs still match
    assert s1.id != s2.id
    assert EpisodeSpec.from_toml(s2.to_toml()).perception.planes == 2


def test_fiducials_one_behind_the_other_in_the_lateral_view_still_calibrate_it(worlds) -> None:
    """maze-v1's F1 and F3 share x: along its lateral beam (y, across the maze's longer x) they
    cast one shadow. The lateral plane is calibrated on the fiducials it sees apart, and maps
    the image as its true geometry does."""
    from autonav.sim.xray import world_calibration

    w = worlds["maze-v1"]
    ep = build_episode(RunSettings(planes=2).spec(w.id), world=w)
    assert ep.lateral is not None and ep.lateral.beam_axis == "y"
    got = ep.localizer.lateral.cal
    true = world_calibration(ep.lateral.world)
    lo, hi = ep.lateral.world.lumen.mesh.bounds
    corners = np.array([[lo[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    assert got.twin_to_image(corners) == pytest.approx(true.twin_to_image(corners), abs=0.5)  # px
