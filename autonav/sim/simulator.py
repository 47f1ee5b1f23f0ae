"""Closed-loop simulator: arm, spinning magnet, robot in the lumen (the hardware stand-in).

Gymnasium-shaped: ``reset(*, seed)`` returns the first state, ``step(command)`` advances one
control period and returns a :class:`StepResult`. The only randomness is the generator made
from the seed, so two runs with one seed match exactly. The physics is the cycle-averaged
model of shared/reference/physics.md (L1): the field axis and weakest field from the
spinning magnet (finite-cylinder truth or the MPC's dipole model), step-out, propulsion,
rolling, gradient pull, weight, wall friction, and confinement by the lumen's signed-distance
field. Positions mm (twin frame), physics SI inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from autonav.control.arm import ArmLimits, ArmState, Clip, arm_step, command_clips
from autonav.control.contact import WallField
from autonav.control.locomotion import Locomotion, slide_velocity_mm_s, velocity_mm_s
from autonav.control.magnetics import mean_spin_frequency
from autonav.control.robots import RobotParams, params_from_spec
from autonav.errors import SettingsError
from autonav.messages import MagnetCommand
from autonav.sim.field import CylinderField, FieldModel
from autonav.world import World

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SimSettings:
    """Settings of :class:`Simulator`.

    Attributes
    ----------
    dt_s : float
        Physics step, s (the cycle-averaged model holds for 5-20 ms).
    step_s : float
        One ``step()``: a control period, s (independent of the imaging rate).
    field_model : {"cylinder", "dipole"}
        Truth model of the magnet: finite cylinder (magpylib) or point dipole.
    noise_mm_per_sqrt_s : float
        Random walk of the robot, mm/sqrt(s) (unmodelled disturbances).
    start_jitter_mm : float
        Standard deviation of the start position around the world's start, mm.
    goal_mm : (3,) float or None
        Episode ends (terminated) when the robot is within ``goal_tolerance_mm`` of it.
    goal_plane_normal : (3,) float or None
        When given, the goal distance ignores the offset along this unit normal (a robot
        resting on the floor of a wide channel is below the goal point on the centerline).
    max_time_s : float
        Episode is truncated after this simulated time, s.
    flow_mean_mm_s : float
        Mean background flow along the lumen (Poiseuille profile), mm/s; 0 = still fluid. It
        enters at the centerline node nearest the world's start and runs away from it along
        every branch (downstream from the inlet, as in the aorta towards the iliacs).
    flow_pulse_hz, flow_pulse_amplitude : float
        Pulsatile flow: mean x (1 + amplitude sin(2 pi f t)).
    gravity : (3,) float
        Unit direction of gravity in the twin frame.
    """

    dt_s: float = 1.0 / 60.0
    step_s: float = 1.0 / 30.0
    field_model: str = "cylinder"
    noise_mm_per_sqrt_s: float = 0.02
    start_jitter_mm: float = 0.0
    goal_mm: tuple[float, float, float] | None = None
    goal_tolerance_mm: float = 2.0
    goal_plane_normal: tuple[float, float, float] | None = None
    max_time_s: float = 120.0
    flow_mean_mm_s: float = 0.0
    flow_pulse_hz: float = 0.0
    flow_pulse_amplitude: float = 0.0
    gravity: tuple[float, float, float] = (0.0, 0.0, -1.0)

    def __post_init__(self) -> None:
        if not (0 < self.dt_s <= 0.05):
            raise SettingsError(f"dt_s must be in (0, 0.05] s, got {self.dt_s}")
        if self.step_s < self.dt_s:
            raise SettingsError("step_s must be at least dt_s")
        if self.field_model not in ("cylinder", "dipole"):
            raise SettingsError(f"field_model must be 'cylinder' or 'dipole', got {self.field_model!r}")
        if self.noise_mm_per_sqrt_s < 0 or self.start_jitter_mm < 0 or self.max_time_s <= 0:
            raise SettingsError("noise, jitter must be >= 0 and max_time_s > 0")
        if abs(float(np.linalg.norm(self.gravity)) - 1.0) > 1e-6:
            raise SettingsError("gravity must be a unit vector")


@dataclass(frozen=True)
class SimState:
    """Truth state of the rig (twin frame).

    Attributes
    ----------
    time_s : float
    robot_position_mm : (3,) float
    robot_heading : (3,) float
        Unit axis of the helix (the field's rotation axis) or the bead's moment direction.
    arm : ArmState
        Magnet position, spin axis, frequency and phase.
    wall_contact : bool
    wall_normal : (3,) float
        Inward wall normal at the robot (zero when not in contact).
    b_min_mT : float
        Weakest field of the cycle at the robot, mT.
    step_out_hz : float
        Step-out frequency at the robot now, Hz (inf for the bead).
    speed_mm_s : float
        Robot speed over the last physics step, mm/s.
    """

    time_s: float
    robot_position_mm: FloatArray
    robot_heading: FloatArray
    arm: ArmState
    wall_contact: bool
    wall_normal: FloatArray
    b_min_mT: float
    step_out_hz: float
    speed_mm_s: float


@dataclass(frozen=True)
class StepResult:
    """What one ``step()`` returns."""

    state: SimState
    contact_s: float
    events: tuple[str, ...]
    clips: tuple[Clip, ...]
    terminated: bool
    truncated: bool
    command: MagnetCommand = field(repr=False, default=None)  # type: ignore[assignment]


@lru_cache(maxsize=8)
def _table(moment: float, diameter_m: float, length_m: float, source: str) -> CylinderField:
    return CylinderField(moment, diameter_m, length_m, source=source)


class Simulator:
    """The rig: world, arm, magnet and robot.

    Parameters
    ----------
    world : World
    settings : SimSettings, optional
    """

    def __init__(self, world: World, settings: SimSettings | None = None, *, centerline: Any = None) -> None:
        self.world = world
        self.settings = settings or SimSettings()
        self.limits = ArmLimits.from_world(world)
        self.robot: RobotParams = params_from_spec(world.robot, world.fluid.viscosity_Pa_s)
        m = world.magnet
        self.field: FieldModel = _table(
            m.moment_A_m2, m.diameter_mm * 1e-3, m.length_mm * 1e-3, self.settings.field_model
        )
        geo = world.geometry
        # Per physics step the robot moves at most one radius (plus half a radius settling), less
        # than a wall plus a robot diameter: it cannot tunnel into a neighbouring channel.
        self._max_step_mm = self.robot.radius_m * 1e3
        # Trilinear error is below a quarter voxel: beyond half a voxel of contact it is exact enough.
        self._near_mm = self.robot.radius_m * 1e3 + 0.5 * geo.pitch_mm
        self._walls = WallField(geo, self._near_mm)
        # Wall samples lie up to about their spacing apart: a probe that far from one is on the wall.
        self._probe_mm = 0.1 + min(geo.pitch_mm, 0.5)
        self._weight_N = self.robot.submerged_weight_N(world.fluid.density_kg_m3)
        self._locomotion = Locomotion.of(self.robot)
        self._gravity_t = tuple(float(c) for c in self.settings.gravity)
        self._free_drag = 6 * math.pi * world.fluid.viscosity_Pa_s * self.robot.radius_m * 3.0
        self._flow: tuple[cKDTree, FloatArray, FloatArray, FloatArray] | None = None
        if self.settings.flow_mean_mm_s:
            self._flow = _flow_field(world, centerline)
        self._rng = np.random.default_rng(0)
        self._state: SimState | None = None
        self._sliding = False
        self._stepped_out = False
        # Wall distance at the robot's last position, keyed by that position (x, y, z), mm.
        self._last_sdf: tuple[tuple[float, float, float], tuple[float, float, float, float]] | None = None

    # -- Gymnasium-like API ---------------------------------------------------

    def reset(self, *, seed: int | None = None) -> SimState:
        """Start an episode: the robot at the world's start (plus jitter), the arm at home."""
        self._rng = np.random.default_rng(seed)
        s = self.settings
        p = np.array(self.world.start.position_mm, float)
        if s.start_jitter_mm:
            for _ in range(100):
                q = p + self._rng.normal(0.0, s.start_jitter_mm, 3)
                if self._walls(*q.tolist())[0] > 0:
                    p = q
                    break
        home = self.limits.project_workspace(np.array(self.world.arm.home_mm, float))
        axis = np.array([0.0, 0.0, 1.0])
        arm = ArmState(home, axis, 0.0, 0.0)
        heading = self._channel_axis(p) if self.robot.kind == "helix" else axis
        self._sliding = False
        self._stepped_out = False
        self._last_sdf = None
        self._state = self._make_state(0.0, p, heading, arm, 0.0)
        return self._state

    def _channel_axis(self, p_mm: FloatArray, radius_mm: float = 5.0) -> FloatArray:
        """Unit direction of the lumen around ``p_mm`` (principal axis of the nearby lumen voxels):
        a helix at rest lies along its channel."""
        geo = self.world.geometry
        idx = np.argwhere(np.asarray(geo.mask))
        pts = geo.origin_mm + (idx + 0.5) * geo.pitch_mm
        near = pts[np.linalg.norm(pts - p_mm, axis=1) < radius_mm]
        if len(near) < 3:
            return np.array([1.0, 0.0, 0.0])
        _, _, vt = np.linalg.svd(near - near.mean(axis=0), full_matrices=False)
        return np.asarray(vt[0] / np.linalg.norm(vt[0]), dtype=np.float64)

    @property
    def state(self) -> SimState:
        if self._state is None:
            raise RuntimeError("call reset() before using the simulator")
        return self._state

    def step(self, command: MagnetCommand) -> StepResult:
        """Advance one control period under ``command``."""
        st = self.state
        s = self.settings
        n = max(1, int(round(s.step_s / s.dt_s)))
        dt = s.step_s / n
        t, p, arm, heading = st.time_s, st.robot_position_mm.copy(), st.arm, st.robot_heading
        clips: list[Clip] = []
        events: list[str] = []
        contact_s = 0.0
        speed = 0.0
        allowed = self.limits.project_workspace(np.asarray(command.position_mm, float))
        clips.extend(command_clips(arm, command, self.limits, s.step_s, t, allowed))
        for _ in range(n):
            arm = arm_step(arm, command, self.limits, dt, allowed)
            p_new, heading, contact, ev = self._robot_step(p, arm, dt, t)
            events.extend(ev)
            dp = p_new - p
            speed = math.sqrt(float(dp @ dp)) / dt
            p = p_new
            t += dt
            if contact:
                contact_s += dt
        state = self._make_state(t, p, heading, arm, speed)
        self._state = state
        terminated = False
        if s.goal_mm is not None:
            e = [a - float(b) for a, b in zip(p.tolist(), s.goal_mm, strict=True)]
            if s.goal_plane_normal is not None:
                en = sum(a * b for a, b in zip(e, s.goal_plane_normal, strict=True))
                e = [a - en * b for a, b in zip(e, s.goal_plane_normal, strict=True)]
            terminated = math.sqrt(sum(a * a for a in e)) <= s.goal_tolerance_mm
        if terminated:
            events.append("goal reached")
        truncated = bool(t >= s.max_time_s and not terminated)
        return StepResult(state, contact_s, tuple(events), tuple(clips), terminated, truncated, command)

    # -- physics --------------------------------------------------------------

    def _make_state(self, t: float, p: FloatArray, heading: FloatArray, arm: ArmState, speed: float) -> SimState:
        xyz = tuple(p.tolist())
        cached = self._last_sdf
        d, gx, gy, gz = cached[1] if cached is not None and cached[0] == xyz else self._walls(*xyz)
        g = np.array([gx, gy, gz])
        contact = d <= self.robot.radius_m * 1e3 + 0.05
        fa = self.field.at((p - arm.position_mm) * 1e-3, arm.axis, arm.phase_rad)
        f_so = self.robot.step_out_hz(fa.b_min_T)
        return SimState(
            time_s=float(t),
            robot_position_mm=np.asarray(p, float).copy(),
            robot_heading=np.asarray(heading, float).copy(),
            arm=arm,
            wall_contact=bool(contact),
            wall_normal=g if contact else np.zeros(3),
            b_min_mT=fa.b_min_T * 1e3,
            step_out_hz=f_so,
            speed_mm_s=speed,
        )

    def _flow_velocity(self, p: FloatArray, t: float) -> FloatArray:
        if self._flow is None:
            return np.zeros(3)
        tree, pts, rad, tang = self._flow
        _, i = tree.query(p)
        r = float(rad[i])
        off = float(np.linalg.norm(p - pts[i]))
        s = self.settings
        mean = s.flow_mean_mm_s * (1 + s.flow_pulse_amplitude * math.sin(2 * math.pi * s.flow_pulse_hz * t))
        return tang[i] * 2.0 * mean * max(0.0, 1.0 - (off / r) ** 2)

    def _confine(
        self, x: float, y: float, z: float, r_mm: float
    ) -> tuple[float, float, float, tuple[float, float, float, float]]:
        """Push a point out of the wall until its clearance is the robot radius (a few iterations)."""
        dn = self._walls(x, y, z)
        for _ in range(4):
            if dn[0] >= r_mm:
                break
            push = r_mm - dn[0] + 1e-3  # a micrometre beyond, so one push usually suffices
            x, y, z = x + push * dn[1], y + push * dn[2], z + push * dn[3]
            dn = self._walls(x, y, z)
        return x, y, z, dn

    def _robot_step(
        self, p: FloatArray, arm: ArmState, dt: float, t: float
    ) -> tuple[FloatArray, FloatArray, bool, list[str]]:
        # Plain floats throughout: this is the simulator's hot loop and numpy on 3-vectors
        # costs more than the arithmetic. Forces N, velocities m/s, positions mm.
        rb = self.robot
        events: list[str] = []
        rel = (p - arm.position_mm) * 1e-3
        fa = self.field.at(rel, arm.axis, arm.phase_rad)
        spinning = abs(arm.frequency_hz) > 0.05
        gw = self._weight_N
        lx, ly, lz = (gw * c for c in self._gravity_t)
        vx = vy = vz = 0.0  # sliding, m/s
        sx = sy = sz = 0.0  # moving through the fluid toward or away from a wall
        hx, hy, hz = fa.n_h.tolist()
        f_swim = 0.0
        roll_n = (0.0, 0.0, 0.0)  # the wall it rolls on: none unless spinning while pressed on one
        if rb.kind == "helix":
            f_so = rb.step_out_hz(fa.b_min_T)
            f_bar = mean_spin_frequency(arm.frequency_hz, f_so)
            out = abs(arm.frequency_hz) > f_so
            if out != self._stepped_out:
                events.append(
                    f"step-out at {t:.2f} s (f = {arm.frequency_hz:.1f} Hz > f_so = {f_so:.1f} Hz)"
                    if out
                    else f"back in step at {t:.2f} s"
                )
                self._stepped_out = out
            f_swim = f_bar
        # Gradient pull: cycle-averaged when spinning, the static field's otherwise (the moment aligns with B).
        fpm = fa.force_per_moment if spinning else self.field.static_force_per_moment(rel, arm.axis, arm.phase_rad)
        fx, fy, fz = fpm.tolist()
        m = rb.moment_A_m2
        lx, ly, lz = lx + m * fx, ly + m * fy, lz + m * fz
        px, py, pz = p.tolist()
        cached = self._last_sdf
        dn = cached[1] if cached is not None and cached[0] == (px, py, pz) else self._walls(px, py, pz)
        d, nx, ny, nz = dn  # computed at the end of the previous physics step
        r_mm = rb.radius_m * 1e3
        contact = d <= r_mm + 0.05
        if contact:
            # The supporting wall is the one the load presses on: in a corner the nearest wall
            # can be a side wall while the weight and pull rest on the floor.
            lmag = math.sqrt(lx * lx + ly * ly + lz * lz)
            if lmag > 0:
                ux, uy, uz = lx / lmag, ly / lmag, lz / lmag
                # Probe where the robot would touch a wall along the load; if a wall is there, its
                # own normal (centre minus the wall point) is the support normal.
                if ux * nx + uy * ny + uz * nz > -0.7:
                    sup = self._walls.support(px, py, pz, ux * r_mm, uy * r_mm, uz * r_mm)
                    if sup is not None:
                        if sup[0] <= self._probe_mm:
                            nx, ny, nz = sup[1:]
                    else:
                        dist_p, (wx, wy, wz) = self._walls.nearest_sample(
                            px + ux * r_mm, py + uy * r_mm, pz + uz * r_mm
                        )
                        if dist_p <= self._probe_mm:
                            ex, ey, ez = px - wx, py - wy, pz - wz
                            en = math.sqrt(ex * ex + ey * ey + ez * ez)
                            if en > 1e-9:
                                nx, ny, nz = ex / en, ey / en, ez / en
            f_n = lx * nx + ly * ny + lz * nz
            normal = max(0.0, -f_n)
            mu = rb.mu_kinetic if self._sliding else rb.mu_static
            svx, svy, svz, self._sliding = slide_velocity_mm_s((lx, ly, lz), (nx, ny, nz), mu, rb.slide_drag_N_s_m)
            vx, vy, vz = vx + 1e-3 * svx, vy + 1e-3 * svy, vz + 1e-3 * svz  # m/s here
            if f_n > 0:
                c = f_n / self._free_drag
                sx, sy, sz = c * nx, c * ny, c * nz
            if spinning and normal > 0:
                roll_n = (nx, ny, nz)
        else:
            self._sliding = False
            c = 1.0 / self._free_drag
            sx, sy, sz = c * lx, c * ly, c * lz
        # Swimming along n_h and rolling on the wall: the locomotion model the controllers invert.
        lx_, ly_, lz_ = velocity_mm_s(self._locomotion, (hx, hy, hz), roll_n, f_swim, arm.frequency_hz)
        k = 1e3 * dt
        mx, my, mz = vx * k + lx_ * dt, vy * k + ly_ * dt, vz * k + lz_ * dt
        # Settling across the fluid onto a wall is fast (free drag is tiny): it is capped on its
        # own, so it cannot scale down propulsion.
        sx, sy, sz = sx * k, sy * k, sz * k
        ls = math.sqrt(sx * sx + sy * sy + sz * sz)
        cap = 0.5 * self._max_step_mm
        if ls > cap:
            sx, sy, sz = sx * (cap / ls), sy * (cap / ls), sz * (cap / ls)
        if self._flow is not None:
            fvx, fvy, fvz = self._flow_velocity(p, t).tolist()
            mx, my, mz = mx + fvx * dt, my + fvy * dt, mz + fvz * dt
        if self.settings.noise_mm_per_sqrt_s:
            nx_, ny_, nz_ = self._rng.normal(0.0, self.settings.noise_mm_per_sqrt_s * math.sqrt(dt), 3).tolist()
            mx, my, mz = mx + nx_, my + ny_, mz + nz_
        ln = math.sqrt(mx * mx + my * my + mz * mz)
        if ln > self._max_step_mm:
            c = self._max_step_mm / ln
            mx, my, mz = mx * c, my * c, mz * c
        qx, qy, qz, dq = self._confine(px + mx + sx, py + my + sy, pz + mz + sz, r_mm)
        # Invariant: clearance never drops below min(robot radius, where it already was); the centre stays inside.
        if dq[0] < min(r_mm, d) - 1e-3 or dq[0] <= 0:
            qx, qy, qz, dq = self._confine(px + mx, py + my, pz + mz, r_mm)  # without settling into the wall
            if dq[0] < min(r_mm, d) - 1e-3 or dq[0] <= 0:
                qx, qy, qz, dq = px, py, pz, dn
        q = np.array([qx, qy, qz])
        self._last_sdf = ((qx, qy, qz), dq)
        heading = fa.n_h
        return q, heading, contact, events


def _flow_field(world: World, centerline: Any = None) -> tuple[cKDTree, FloatArray, FloatArray, FloatArray]:
    """Centerline points (n, 3) mm, lumen radii (n,) mm and unit downstream tangents (n, 3) for the flow.

    Each branch is oriented away from the node nearest the world's start (graph distance along
    the branches), so the flow is continuous through the junctions; ``centerline`` is the
    world's graph when the caller has it (extracted here otherwise).
    """
    import networkx as nx

    from autonav.planning.centerline import extract_centerline

    cl = centerline if centerline is not None else extract_centerline(world.lumen, geometry=world.geometry)
    g = cl.graph
    if g.number_of_edges() == 0:
        raise SettingsError("flow needs a lumen with branches (its medial axis is a point)")
    nodes = list(g.nodes)
    pos = np.array([g.nodes[n]["position_mm"] for n in nodes], float)
    source = nodes[int(np.argmin(np.linalg.norm(pos - np.asarray(world.start.position_mm, float), axis=1)))]

    def length(a: Any, b: Any, keyed: dict[Any, dict[str, Any]]) -> float:  # a multigraph's parallel branches
        return min(float(np.linalg.norm(np.diff(e["points_mm"], axis=0), axis=1).sum()) for e in keyed.values())

    dist = nx.single_source_dijkstra_path_length(g, source, weight=length)
    P, R, T = [], [], []
    for a, b, _, d in g.edges(keys=True, data=True):
        p = np.asarray(d["points_mm"], float)
        # The polyline's own order, then turned downstream: from the node nearer the source.
        first_is_a = np.linalg.norm(p[0] - g.nodes[a]["position_mm"]) <= np.linalg.norm(
            p[0] - g.nodes[b]["position_mm"]
        )
        down_from = a if dist.get(a, np.inf) <= dist.get(b, np.inf) else b
        sign = 1.0 if (down_from == a) == bool(first_is_a) else -1.0
        tg = sign * np.gradient(p, axis=0) if len(p) > 1 else np.zeros_like(p)
        P.append(p)
        R.append(np.asarray(d["radius_mm"], float))
        T.append(tg)
    pts, rad, tang = np.vstack(P), np.concatenate(R), np.vstack(T)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    return cKDTree(pts), pts, rad, tang
