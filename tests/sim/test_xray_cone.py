"""The cone-beam C-arm in the simulator: projection, magnification, pose calibration and ray localization.

Every figure is checked against the closed-form pinhole geometry of :class:`CArm`: a point
images at ``P x``, a small object at depth d from the source is ``f / d`` px per mm, and a ray
behind a pixel meets the lumen's floor where the robot rests.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autonav.errors import CalibrationError, WorldError
from autonav.perception.carm import world_carm
from autonav.perception.localize import ray_point
from autonav.perception.raydepth import LumenDepth
from autonav.sim.xray import XRayCamera, XRaySettings, plane_calibration, world_calibration
from autonav.world import CArmSpec, World, load_world

CLEAN = XRaySettings(dose_photons_per_px=1e7, blur_sigma_px=0.0, vignetting=0.0, abc=False)


def _with(world: World, **carm: float) -> World:
    spec = CArmSpec(sid_mm=1000.0, sod_mm=900.0, **carm)  # type: ignore[arg-type]
    return dataclasses.replace(world, imaging=dataclasses.replace(world.imaging, carm=spec))


@pytest.fixture(scope="module")
def bead_world(worlds) -> World:
    """aorta-v1 under an oblique C-arm (LAO 25, cranial 10) with a 5 mm bead as its robot."""
    w = worlds["aorta-v1"]
    bead = dataclasses.replace(w.robot, kind="bead", diameter_mm=5.0, length_mm=5.0, pitch_mm=0.0)
    return dataclasses.replace(_with(w, lao_deg=25.0, cranial_deg=10.0), robot=bead)


def _shadow(cam: XRayCamera, p_mm: np.ndarray) -> np.ndarray:
    """-log of the frame with the robot at ``p_mm`` over the frame without it: the robot's attenuation per px."""
    h = np.array([0.0, 1.0, 0.0])
    with_robot = cam.render(0.0, 0, p_mm, h).image.astype(float) + 0.5
    cam.reset()
    empty = cam.render(0.0, 0, None, h).image.astype(float) + 0.5
    cam.reset()
    return np.asarray(-np.log(with_robot / empty), float)


def test_the_isocenter_plane_is_framed_as_the_parallel_camera(worlds) -> None:
    w = worlds["aorta-v1"]
    carm = world_carm(w)
    assert carm is not None
    parallel = world_calibration(dataclasses.replace(w, imaging=dataclasses.replace(w.imaging, carm=None)))
    iso = np.asarray(carm.isocenter_mm)
    proj = carm.projection
    # The isocenter images where the parallel camera puts it, at the world's pixel size.
    assert proj.project(iso[None])[0] == pytest.approx(parallel.twin_to_image(iso[None, :2])[0], abs=1e-9)
    assert float(proj.px_per_mm(iso[None])[0]) == pytest.approx(1.0 / w.imaging.pixel_size_mm, rel=1e-12)
    # Other depths: magnified by (sod / depth); 10 mm nearer the source is 10/890 larger.
    near = iso + np.array([0.0, 0.0, 10.0])
    assert float(proj.px_per_mm(near[None])[0]) * w.imaging.pixel_size_mm == pytest.approx(900.0 / 890.0, rel=1e-12)
    # The isocenter plane's homography is exact in that plane.
    cal = plane_calibration(proj, float(iso[2]))
    q = iso + np.array([[20.0, -30.0, 0.0], [-5.0, 12.0, 0.0]])
    assert cal.twin_to_image(q) == pytest.approx(proj.project(q), abs=1e-9)


def test_a_bead_images_at_its_projection_and_at_its_magnification(bead_world: World) -> None:
    cam = XRayCamera(bead_world, CLEAN)
    proj = cam.projection
    assert proj is not None
    c = np.asarray(world_carm(bead_world).isocenter_mm)  # type: ignore[union-attr]
    areas = []
    for dz in (-15.0, 15.0):
        p = c + np.array([8.0, -20.0, dz])
        a = _shadow(cam, p)
        v, u = np.nonzero(a > 0.05)
        wgt = a[v, u]
        centroid = np.array([(u * wgt).sum(), (v * wgt).sum()]) / wgt.sum()
        assert centroid == pytest.approx(proj.project(p[None])[0], abs=0.05)
        # The disc's area in px: pi (r f / d)^2. Its rim's pixels are partly covered (2 x 2
        # samples each): counted from a shadow of 0.3 (-log of the display's ratio) on.
        r_px = 2.5 * float(proj.px_per_mm(p[None])[0])
        area = float((a > 0.3).sum())
        assert area == pytest.approx(np.pi * r_px**2, rel=0.04)
        areas.append(area)
    # 30 mm of depth at ~900 mm: (915 / 885)^2 = 1.069 times the area nearer the source.
    assert areas[1] / areas[0] == pytest.approx(((900 + 15.0) / (900 - 15.0)) ** 2, rel=0.03)


def test_the_pose_is_calibrated_from_four_fiducials_and_two_are_refused(worlds) -> None:
    from autonav.episode.builder import build_episode
    from autonav.episode.spec import EpisodeSpec

    w = _with(worlds["aorta-v1"], lao_deg=25.0, cranial_deg=10.0)
    ep = build_episode(EpisodeSpec(world="aorta-v1", goal="ILIAC_A"), world=w)
    truth = world_carm(w)
    assert ep.projection is not None and truth is not None
    pts = np.array([w.start.position_mm, w.goals[0].position_mm, w.goals[1].position_mm])
    # Fiducial centres found to about half a pixel: the lumen's points reproject within 1 px.
    assert np.abs(ep.projection.project(pts) - truth.projection.project(pts)).max() < 1.0
    assert ep.projection.rms_px < 1.0
    two = dataclasses.replace(w, fiducials=w.fiducials[:2])
    with pytest.raises(CalibrationError, match="pose calibration needs 4"):
        build_episode(EpisodeSpec(world="aorta-v1", goal="ILIAC_A"), world=two)


def test_the_ray_meets_the_floor_where_the_robot_rests_and_a_plane_map_does_not(worlds) -> None:
    """Oblique beam (LAO 25): the detection's ray and the lumen's floor give the 3-D point."""
    w = _with(worlds["aorta-v1"], lao_deg=25.0, cranial_deg=10.0)
    proj = world_carm(w).projection  # type: ignore[union-attr]
    geo = w.geometry
    depth = LumenDepth(geo, w.robot.radius_mm, np.asarray(w.start.position_mm, float))
    # The robot resting on the floor below two points of the route (the floor from a vertical chain).
    errs, plane_errs = [], []
    cal = world_calibration(w)
    for xy in ((221.9, 160.0), (226.0, 125.0)):
        z, _ = depth(*xy)
        truth = np.array([xy[0], xy[1], z])
        px = proj.project(truth[None])[0]
        got = ray_point(proj, px, depth)
        errs.append(float(np.linalg.norm(got - truth)))
        plane_errs.append(float(np.linalg.norm(cal.image_to_twin(px[None])[0] - truth[:2])))
    assert max(errs) < 0.02
    # The isocenter plane's map puts the same detections 0.3 mm or more away (depth x the ray's slope).
    assert min(plane_errs) > 0.3


def test_the_carm_table_is_read_and_bad_values_are_named(world_copy) -> None:
    p = world_copy("aorta-v1")
    w = load_world(p)
    assert w.imaging.carm == CArmSpec(sid_mm=1000.0, sod_mm=900.0)
    assert w.summary()["imaging"]["projection"] == "cone-beam" and w.summary()["imaging"]["sod_mm"] == 900.0
    text = p.read_text()
    p.write_text(text.replace("sod_mm = 900.0", "sod_mm = 1200.0"))
    with pytest.raises(WorldError, match=r"imaging\.carm\.sod_mm.*less than sid_mm"):
        load_world(p)
    p.write_text(text.replace("sod_mm = 900.0", "sod_mm = 900.0\nfocus = 3"))
    with pytest.raises(WorldError, match=r"imaging\.carm\.focus.*unknown key"):
        load_world(p)
    p.write_text(text.replace("sod_mm = 900.0", "sod_mm = 900.0\nlao_deg = 150.0"))
    with pytest.raises(WorldError, match=r"imaging\.carm\.lao_deg"):
        load_world(p)


def test_the_pose_holds_at_an_oblique_view_and_bad_set_ups_are_named(worlds) -> None:
    from autonav.errors import SettingsError
    from autonav.perception.carm import calibrate_carm
    from autonav.perception.localize import make_localizer

    w = _with(worlds["aorta-v1"], lao_deg=45.0, cranial_deg=-15.0)
    carm = world_carm(w)
    assert carm is not None
    cam = XRayCamera(w, XRaySettings())
    first = cam.render(0.0, 0, None, np.array([0.0, 1.0, 0.0]))
    mm = np.array([f.position_mm for f in w.fiducials])
    proj, px = calibrate_carm(first.image, mm, carm)
    assert proj.rms_px < 1.0
    assert float(proj.beam @ carm.projection.beam) > np.cos(np.radians(0.5))
    assert np.abs(px - carm.projection.project(mm)).max() < 1.5
    blank = np.full_like(first.image, 128)
    with pytest.raises(CalibrationError, match="fiducial 1 not found within 40 px"):
        calibrate_carm(blank, mm, carm)
    steep = world_carm(_with(worlds["aorta-v1"], lao_deg=70.0))
    assert steep is not None
    with pytest.raises(SettingsError, match="70 degrees from the twin's vertical"):
        make_localizer(w, world_calibration(w), "classical", projection=steep.projection)
