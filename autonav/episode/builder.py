"""Build an episode from its spec: world assets, simulator, camera, calibration, perception, control, safety.

Every component can be handed in as an instance instead (tests, benchmarks, a generated
world); what is not given is built from the spec.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autonav.control.arm import ArmLimits
from autonav.control.placement import Placement, choose_offset
from autonav.control.robots import params_from_spec
from autonav.control.settings import ControlSettings, MPCSettings
from autonav.control.stack import ControlStack, make_control
from autonav.episode.assets import WorldAssets
from autonav.episode.spec import EpisodeSpec
from autonav.errors import CalibrationError
from autonav.loop import Navigator, NavigatorSettings, Supervisor, SupervisorSettings
from autonav.perception.biplane import BiplaneLocalizer, LateralDepth, LateralView, lateral_view
from autonav.perception.calibrate import Calibration, find_fiducials
from autonav.perception.carm import Projection, calibrate_carm, world_carm
from autonav.perception.localize import FrameLocalizer, make_localizer, start_depth
from autonav.perception.raydepth import LumenDepth
from autonav.perception.track import ConstantDepth, DepthModel
from autonav.sim.faults import FaultInjector
from autonav.sim.simulator import SimSettings, SimState, Simulator
from autonav.sim.xray import XRayCamera, XRaySettings, plane_calibration, world_calibration
from autonav.world import NamedPoint, World, resolve_world

FloatArray = NDArray[np.float64]


@dataclass
class Episode:
    """A built episode, ready for :func:`autonav.episode.loop.run_loop` (its parts keep their own state)."""

    spec: EpisodeSpec
    world: World
    assets: WorldAssets
    goals: list[NamedPoint]
    period_s: float
    control_settings: ControlSettings
    limits: ArmLimits
    sim: Simulator
    state: SimState
    camera: XRayCamera | None
    calibration: Calibration
    localizer: FrameLocalizer | None
    navigator: Navigator
    supervisor: Supervisor
    faults: FaultInjector
    infeasible: str | None  # why no feasible route exists (the run is refused), or None
    lateral_camera: XRayCamera | None = None  # biplane: the lateral C-arm, rendering lateral.world
    lateral: LateralView | None = None  # biplane: the lateral plane's turn of the world
    projection: Projection | None = None  # a cone-beam C-arm's calibrated projection (calibration: its isocenter plane)
    placement: Placement | None = None  # where the magnet rides, when chosen from the route (placement "auto")

    @property
    def goal_label(self) -> str:
        return ",".join(g.name for g in self.goals)


def _offset_calibration(cal: Calibration, offset_mm: FloatArray) -> Calibration:
    """The calibration with the twin shifted by ``offset_mm`` (a calibration error)."""
    T = cal.T_image_twin @ np.array([[1.0, 0, offset_mm[0]], [0, 1.0, offset_mm[1]], [0, 0, 1.0]])
    return Calibration(T, cal.kind, cal.residual_rms_px, cal.tre_mm)


def _offset_projection(proj: Projection, offset_mm: FloatArray) -> Projection:
    """The projection with the twin shifted by ``offset_mm`` in x-y (the same calibration error)."""
    S = np.eye(4)
    S[0, 3], S[1, 3] = float(offset_mm[0]), float(offset_mm[1])
    return Projection(np.asarray(proj.P_image_twin, float) @ S, proj.rms_px)


def build_episode(
    spec: EpisodeSpec,
    *,
    world: World | None = None,
    assets: WorldAssets | None = None,
    control: ControlStack | None = None,
    control_settings: ControlSettings | None = None,
    mpc: MPCSettings | None = None,
    localizer: FrameLocalizer | None = None,
) -> Episode:
    """Build the components of ``spec`` (or take the ones given) and reset the simulator.

    Feasibility comes first: when no feasible route joins the start and the goals, the
    episode is built with ``infeasible`` set and nothing moves when it is run.
    """
    from autonav.errors import InfeasibleRouteError, NoRouteError
    from autonav.planning.route import plan_route

    w = world if world is not None else resolve_world(spec.world)
    wa = assets if assets is not None else WorldAssets.of(w)
    goals = [w.goal(n.strip()) for n in spec.goal.split(",")] if spec.goal else [w.goals[0]]
    pps = spec.pps or w.imaging.pulse_rate_pps
    period = 1.0 / pps
    cs = control_settings or ControlSettings(period_s=period)
    if abs(cs.period_s - period) > 1e-12:
        cs = ControlSettings(**{**cs.__dict__, "period_s": period})
    placement = None
    if spec.actuation.placement == "above" or (spec.actuation.placement == "auto" and control_settings is None):
        # Where the magnet rides, from the route planned from the world's start (control
        # settings handed in keep their offset under "auto": it is the caller's choice).
        placement = _placement(wa, w, goals, cs.magnet_offset_mm, force=spec.actuation.placement == "above")
        if placement is not None and placement.above:
            cs = ControlSettings(**{**cs.__dict__, "magnet_offset_mm": placement.offset_mm})
    robot = params_from_spec(w.robot, w.fluid.viscosity_Pa_s)
    limits = ArmLimits.from_world(w)
    stack = control or make_control(
        spec.policy.controller,
        robot,
        limits,
        w.magnet.moment_A_m2,
        cs,
        mpc,
        actuation=spec.actuation.kind,
        fluid_density_kg_m3=w.fluid.density_kg_m3,
    )
    contact = wa.contact_model(cs.magnet_offset_mm)
    goal = goals[-1]
    # The goal counts as reached within the tolerance in the plane of the wall the robot rests on there.
    gc = contact.at(np.asarray(goal.position_mm, float))
    rig = spec.rig
    sim = Simulator(
        w,
        SimSettings(
            step_s=period,
            dt_s=min(1.0 / 60.0, period),
            field_model=rig.field_model,
            start_jitter_mm=rig.start_jitter_mm,
            noise_mm_per_sqrt_s=rig.noise_mm_per_sqrt_s,
            goal_mm=goal.position_mm if len(goals) == 1 else None,  # several goals: the loop checks them
            goal_tolerance_mm=cs.goal_tolerance_mm,
            goal_plane_normal=None if gc.support_normal is None else tuple(float(x) for x in gc.support_normal),  # type: ignore[arg-type]
            max_time_s=spec.max_time_s,
            flow_mean_mm_s=rig.flow_mean_mm_s,
            flow_pulse_hz=rig.flow_pulse_hz,
            flow_pulse_amplitude=rig.flow_pulse_amplitude,
        ),
        centerline=wa.centerline,
    )
    state = sim.reset(seed=spec.seed)
    infeasible = None
    try:
        frm = state.robot_position_mm
        for g in goals:
            plan_route(wa.centerline, frm, np.asarray(g.position_mm), w.robot, index=wa.route_index)
            frm = np.asarray(g.position_mm)
    except (InfeasibleRouteError, NoRouteError) as exc:
        infeasible = str(exc)
    faults = FaultInjector(spec.faults, spec.seed)
    cam: XRayCamera | None = None
    lat_cam: XRayCamera | None = None
    lateral: LateralView | None = None
    cal = world_calibration(w)
    carm = world_carm(w)
    proj = None if carm is None else carm.projection
    loc = localizer
    per = spec.perception
    if per.kind == "xray" and infeasible is None:
        cam = XRayCamera(
            w, XRaySettings(dose_photons_per_px=per.dose_photons_per_px, mode=per.mode, pps=pps), seed=spec.seed
        )
        if per.auto_calibrate:
            cal, proj = _set_up_calibration(cam, w, period, state.robot_heading, spec.seed)
        off = faults.calibration_offset_mm()
        if off is not None:
            cal = _offset_calibration(cal, off)
            proj = None if proj is None else _offset_projection(proj, off)
        if loc is None:
            # "start": make_localizer's own prior, the start's depth (known to a sixth of the lumen's depth).
            depth: DepthModel | None = None
            if spec.estimator.depth == "centerline":
                depth = wa.depth
            elif spec.estimator.depth == "lumen":
                depth = LumenDepth(
                    wa.geometry, w.robot.radius_mm, np.asarray(w.start.position_mm, float), contact.load_direction
                )
            if per.planes == 2:
                # Biplane: the lateral plane's estimate gives the depth; the prior above only
                # where the lateral view has lost the robot.
                lateral = lateral_view(w)
                lw = lateral.world
                lat_cam = XRayCamera(
                    lw,
                    XRaySettings(
                        dose_photons_per_px=per.dose_photons_per_px,
                        mode=per.mode,
                        pps=pps,
                        # Metered on the phantom, as bright there as the frontal image: it looks
                        # through the block's whole width.
                        abc_anatomy_mean=cam.anatomy_mean(),
                    ),
                    seed=spec.seed + 7919,  # its own quantum noise, from the run's seed
                )
                lat_cal = (
                    _set_up_calibration(lat_cam, lw, period, state.robot_heading, spec.seed + 7919)[0]
                    if per.auto_calibrate
                    else world_calibration(lw)
                )
                lat_depth = LateralDepth(depth if depth is not None else start_depth(w))
                lo, hi = lw.lumen.mesh.bounds
                lat_loc = make_localizer(
                    lw,
                    lat_cal,
                    per.detector,
                    depth=ConstantDepth(0.5 * float(lo[2] + hi[2]), float(hi[2] - lo[2]) + 1.0),
                )
                loc = BiplaneLocalizer(
                    make_localizer(w, cal, per.detector, depth=lat_depth, projection=proj), lat_loc, lat_depth
                )
            else:
                loc = make_localizer(
                    w, cal, per.detector, depth=depth, projection=proj, magnification=spec.estimator.magnification
                )
    supervisor = Supervisor(limits, SupervisorSettings(spec.safety.lost_timeout_s))
    nav = Navigator(
        wa.centerline,
        w.robot,
        stack,
        supervisor,
        np.asarray(goals[0].position_mm),
        loc if per.kind == "xray" else None,
        NavigatorSettings(spec.planner.replan_margin_mm, spec.planner.replan_interval_s),
        contact=contact,
        route_index=wa.route_index,
    )
    return Episode(
        spec,
        w,
        wa,
        goals,
        period,
        cs,
        limits,
        sim,
        state,
        cam,
        cal,
        loc if per.kind == "xray" else None,
        nav,
        supervisor,
        faults,
        infeasible,
        lat_cam,
        lateral,
        proj if per.kind == "xray" else None,
        placement,
    )


def _placement(
    wa: WorldAssets, w: World, goals: list[NamedPoint], below_mm: tuple[float, float, float], force: bool
) -> Placement | None:
    """The magnet's placement for the route through ``goals`` (None when no route is planned: the
    feasibility check that follows names why)."""
    from autonav.errors import InfeasibleRouteError, NoRouteError
    from autonav.planning.route import plan_route

    pts = []
    frm = np.asarray(w.start.position_mm, float)
    try:
        for g in goals:
            r = plan_route(wa.centerline, frm, np.asarray(g.position_mm, float), w.robot, index=wa.route_index)
            pts.append(np.asarray(r.points_mm, float))
            frm = np.asarray(g.position_mm, float)
    except (InfeasibleRouteError, NoRouteError):
        return None
    return choose_offset(wa.centerline, np.vstack(pts), below_mm, force_above=force)


def _set_up_calibration(
    cam: XRayCamera, w: World, period: float, heading: NDArray[np.float64], seed: int
) -> tuple[Calibration, Projection | None]:
    """The seed's workflow: fiducials in the first image, before the robot moves (no robot drawn:
    the C-arm image of the phantom taken at set-up); the camera's clip then starts afresh.

    Only fiducials that image apart from every one kept before are matched: two that lie one
    behind the other along the beam (frontal fiducials seen by a biplane system's lateral
    plane) cast one shadow.

    A cone-beam C-arm's pose is fitted instead, its fiducials matched where its nominal pose
    images them (:func:`~autonav.perception.carm.calibrate_carm`, four fiducials or more):
    returned with the map of its isocenter's plane. A parallel camera returns None for the
    projection.
    """
    first = cam.render(-period, -1, None, heading)
    fids: list = []
    for f in w.fiducials:
        if all(math.dist(f.position_mm[:2], g.position_mm[:2]) > f.diameter_mm + g.diameter_mm for g in fids):
            fids.append(f)
    mm = np.array([f.position_mm for f in fids])
    dia = np.array([f.diameter_mm for f in fids])
    if len(mm) < 2:
        raise CalibrationError(
            f"world {w.id} has {len(mm)} fiducial(s) that image apart: automatic calibration needs 2"
        )
    carm = world_carm(w)
    if carm is None:
        cal, _ = find_fiducials(first.image, mm, dia, prior=world_calibration(w))
        cam.reset(seed=seed)
        return cal, None
    proj, _ = calibrate_carm(first.image, mm, carm)
    cam.reset(seed=seed)
    return plane_calibration(proj, float(carm.isocenter_mm[2]), "pose"), proj
