"""Controllers: from the robot's estimate and a route to a magnet command.

Three controllers share one ``Controller`` protocol and one actuation map (desired robot
velocity -> field axis and signed frequency -> Mahoney-Abbott magnet axis):

- :class:`PurePursuit`, the baseline: steer at a look-ahead point on the route;
- :class:`CascadedMPC` (``"mpc"``, the default): a CasADi QP over robot velocities on a
  horizon (contouring to the route, lateral corridor from the lumen radius, speed bound
  from the motor and step-out limits), then the actuation map, with a slower magnet-
  placement loop;
- :class:`~autonav.control.mpc.NonlinearMPC` (``"nmpc"``): the full model in one NLP.

Every command is rate-limited to what the arm can do in one period and projected into
the workspace, so nothing beyond a limit is ever sent. Units: mm, s, Hz, rad; SI only
inside the magnetics.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from autonav.control import magnetics as mg
from autonav.control.arm import ArmLimits, ArmState
from autonav.control.robots import RobotParams
from autonav.errors import SettingsError
from autonav.messages import Estimate, MagnetCommand, Route

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class ControlSettings:
    """Settings shared by the controllers.

    Attributes
    ----------
    period_s : float
        Control period (one command per period), s.
    speed_mm_s : float
        Cruise speed along the route, mm/s.
    gamma : float
        Fraction of the step-out frequency the controller may use.
    magnet_offset_mm : (3,) float
        Nominal magnet position relative to the robot, mm (below the phantom by default:
        the pull then presses the robot onto the floor instead of lifting it).
    goal_tolerance_mm : float
        Distance at which the goal counts as reached, mm.
    lookahead_mm : float
        Pure pursuit look-ahead, mm.
    accel_mm_s2 : float
        Deceleration used to slow down before the goal, mm/s^2.
    """

    period_s: float = 1.0 / 15.0
    speed_mm_s: float = 8.0
    gamma: float = 0.75
    magnet_offset_mm: tuple[float, float, float] = (0.0, 0.0, -150.0)
    goal_tolerance_mm: float = 1.5
    lookahead_mm: float = 4.0
    accel_mm_s2: float = 20.0

    def __post_init__(self) -> None:
        if not (0 < self.period_s <= 1.0):
            raise SettingsError(f"period_s must be in (0, 1] s, got {self.period_s}")
        if self.speed_mm_s <= 0 or not (0 < self.gamma <= 1):
            raise SettingsError("speed_mm_s must be positive and gamma in (0, 1]")
        if self.goal_tolerance_mm <= 0 or self.lookahead_mm <= 0 or self.accel_mm_s2 <= 0:
            raise SettingsError("goal_tolerance_mm, lookahead_mm and accel_mm_s2 must be positive")


@dataclass(frozen=True)
class ControlOutput:
    """One controller decision: the command, and what it took to make it."""

    command: MagnetCommand
    solve_ms: float
    status: str  # "ok", "fallback: ...", "hold: ..."
    desired_velocity_mm_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    info: dict[str, Any] = field(default_factory=dict)


class Controller(Protocol):
    """What the loop needs from a controller."""

    name: str

    def reset(self) -> None: ...

    def __call__(self, est: Estimate, route: Route, arm: ArmState, t_s: float) -> ControlOutput: ...


# --------------------------------------------------------------------------- shared actuation map


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


@dataclass(frozen=True)
class Actuation:
    """Maps a desired robot velocity to a magnet command, within the arm's limits.

    Parameters
    ----------
    robot : RobotParams
    limits : ArmLimits
    settings : ControlSettings
    """

    robot: RobotParams
    limits: ArmLimits
    settings: ControlSettings
    magnet_moment_A_m2: float

    @property
    def mm_per_rev(self) -> float:
        """Advance per revolution, mm: k_v for the helix, eta 2 pi R for a rolling bead."""
        r = self.robot
        return r.m_per_rev * 1e3 if r.kind == "helix" else r.roll_efficiency * 2 * math.pi * r.radius_m * 1e3

    def max_speed_mm_s(self, distance_mm: float) -> float:
        """Speed bound from the motor limit and gamma x step-out at this magnet distance."""
        f_so = self.robot.step_out_hz(
            float(mg.min_field_over_cycle(self.magnet_moment_A_m2, np.array([distance_mm * 1e-3, 0, 0])))
        )
        f_lim = min(self.limits.max_frequency_hz, self.settings.gamma * f_so)
        return self.mm_per_rev * f_lim

    def field_for_velocity(
        self, v_mm_s: FloatArray, current_n_h: FloatArray, floor_normal: FloatArray
    ) -> tuple[FloatArray, float]:
        """(n_h, signed f) that moves the robot at ``v_mm_s``; the sign keeps n_h near the current axis.

        On the floor a spinning helix also rolls sideways, v = f (k_v n_h + b n_h x n_floor) with
        b = eta_r 2 pi R: the field axis is turned by atan(b / k_v) so the sum points where wanted.
        A bead only rolls: v = b f (n_h x n_floor).
        """
        speed = float(np.linalg.norm(v_mm_s))
        if speed < 1e-9:
            return current_n_h, 0.0
        n = _unit(floor_normal)
        r = self.robot
        b = r.roll_efficiency * 2 * math.pi * r.radius_m * 1e3  # mm per revolution of rolling
        if r.kind == "helix":
            a = r.m_per_rev * 1e3
            v_t = v_mm_s - float(v_mm_s @ n) * n
            if float(np.linalg.norm(v_t)) < 1e-9:
                n_h, f = _unit(v_mm_s) * r.handedness, speed / a
            else:
                u = _unit(v_t)
                w = np.cross(n, u)
                # Propulsion a along n_h, rolling b along n_h x n (signs flip together with f and handedness).
                psi = math.atan2(b, a * r.handedness)
                n_h = math.cos(psi) * u * r.handedness + math.sin(psi) * w
                n_h = _unit(n_h)
                f = float(np.linalg.norm(v_t)) / math.hypot(a, b)
        else:
            n_h = _unit(np.cross(n, _unit(v_mm_s)))
            f = speed / b
        if float(n_h @ current_n_h) < 0:
            n_h, f = -n_h, -f  # reverse with a negative frequency instead of flipping the axis
        return n_h, f

    def command(
        self,
        robot_mm: FloatArray,
        arm: ArmState,
        n_h: FloatArray,
        f_hz: float,
        t_s: float,
        offset_mm: FloatArray | None = None,
    ) -> tuple[MagnetCommand, dict[str, Any]]:
        """Magnet command: placement loop, Mahoney-Abbott axis, every limit respected."""
        s = self.settings
        lim = self.limits
        dt = s.period_s
        target = robot_mm + (np.asarray(s.magnet_offset_mm) if offset_mm is None else offset_mm)
        target = lim.project_workspace(target)
        step = target - arm.position_mm
        # One command per period: a step the arm can make within the period is never clipped.
        vmax = 0.9 * lim.max_speed_mm_s * dt
        n = float(np.linalg.norm(step))
        pos = arm.position_mm + (step * (vmax / n) if n > vmax else step)
        pos = lim.project_workspace(pos)
        # Axis for the desired field axis at the robot, from where the magnet will be.
        want = np.asarray(mg.magnet_axis_for_field_axis((robot_mm - pos) * 1e-3, n_h))
        ang = math.acos(float(np.clip(want @ arm.axis, -1.0, 1.0)))
        max_ang = 0.9 * lim.max_axis_rate_rad_s * dt
        axis = want if ang <= max_ang else _slerp(arm.axis, want, max_ang / ang)
        r_mm = float(np.linalg.norm(robot_mm - pos))
        c = float(mg.min_field_over_cycle(self.magnet_moment_A_m2, np.array([r_mm * 1e-3, 0, 0])))
        f_lim = min(lim.max_frequency_hz, s.gamma * self.robot.step_out_hz(c))
        f = float(np.clip(f_hz, -f_lim, f_lim))
        # While the axis is still turning the field points elsewhere: scale the speed down.
        achieved = np.asarray(mg.field_axis_for_magnet_axis((robot_mm - pos) * 1e-3, axis))
        align = float(achieved @ n_h)
        if align < 0.7:
            f *= max(0.0, align)
        return MagnetCommand(pos, _unit(axis), f, t_s), {
            "f_limit_hz": f_lim,
            "magnet_distance_mm": r_mm,
            "axis_alignment": align,
        }


def _slerp(a: FloatArray, b: FloatArray, t: float) -> FloatArray:
    ang = math.acos(float(np.clip(a @ b, -1.0, 1.0)))
    if ang < 1e-9:
        return b
    if abs(ang - math.pi) < 1e-6:
        perp = _unit(np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0]))
        return _unit(a * math.cos(t * ang) + perp * math.sin(t * ang))
    return _unit((math.sin((1 - t) * ang) * a + math.sin(t * ang) * b) / math.sin(ang))


def current_field_axis(robot_mm: FloatArray, arm: ArmState) -> FloatArray:
    return np.asarray(mg.field_axis_for_magnet_axis((robot_mm - arm.position_mm) * 1e-3, arm.axis))


def floor_normal(offset_mm: tuple[float, float, float]) -> FloatArray:
    """The wall the pull presses the robot on faces away from the magnet."""
    return -_unit(np.asarray(offset_mm, float))


def _progress(route: Route, p: FloatArray, plane_normal: FloatArray | None = None) -> tuple[int, float, float]:
    """Nearest route index, its arc length and the distance to the route, mm.

    With ``plane_normal`` the distance ignores the offset along it: a robot resting on the
    floor is several mm below the centerline of a wide channel, which must not make the
    route's first (higher) points look nearer than the ones beside it.
    """
    if plane_normal is None:
        i, d = route.closest(p)
        return i, float(route.arc_length_mm[i]), d
    diff = route.points_mm - p
    diff = diff - np.outer(diff @ plane_normal, plane_normal)
    d2 = np.einsum("ij,ij->i", diff, diff)
    i = int(np.argmin(d2))
    return i, float(route.arc_length_mm[i]), float(math.sqrt(d2[i]))


def _plane_distance(e: FloatArray, plane_normal: FloatArray) -> float:
    """|e| without its component along the unit ``plane_normal``, mm."""
    return float(np.linalg.norm(e - float(e @ plane_normal) * plane_normal))


def _goal_distance(route: Route, p: FloatArray, plane_normal: FloatArray) -> float:
    """Distance to the route's end, ignoring the offset along the floor normal, mm."""
    return _plane_distance(route.points_mm[-1] - p, plane_normal)


def _target_speed(s: ControlSettings, remaining_mm: float, v_cap: float) -> float:
    return max(0.0, min(s.speed_mm_s, v_cap, math.sqrt(2 * s.accel_mm_s2 * max(remaining_mm, 0.0))))


def horizon_reference(
    act: Actuation, route: Route, p0: FloatArray, N: int
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, float]:
    """Reference for an N-step horizon: route points spaced by the planned speed profile.

    Returns arc lengths (N,), points (N, 3), unit tangents (N, 3), corridor half-widths
    (lumen radius - robot radius - margin, N), planned speeds (N,) and the speed bound, mm, mm/s.
    """
    s = act.settings
    _, s_here, _ = _progress(route, p0, floor_normal(s.magnet_offset_mm))
    v_cap = act.max_speed_mm_s(float(np.linalg.norm(np.asarray(s.magnet_offset_mm))))
    sk, refs, vref = s_here, [], []
    for _ in range(N):
        v = _target_speed(s, route.length_mm - sk, v_cap)
        sk = min(route.length_mm, sk + s.period_s * v)
        refs.append(sk)
        vref.append(v)
    ra = np.array(refs)
    R = np.column_stack([np.interp(ra, route.arc_length_mm, route.points_mm[:, k]) for k in range(3)])
    T = np.column_stack([np.interp(ra, route.arc_length_mm, route.tangent[:, k]) for k in range(3)])
    T /= np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-12)
    W = np.maximum(np.interp(ra, route.arc_length_mm, route.radius_mm) - route.robot_radius_mm - route.margin_mm, 0.05)
    return ra, R, T, W, np.array(vref), v_cap


def stop_reason(est: Estimate, route: Route, act: Actuation) -> str | None:
    """Why a controller must hold instead of driving: robot lost, or already at the goal."""
    if not est.valid:
        return "robot lost"
    s = act.settings
    if _goal_distance(route, est.position_mm, floor_normal(s.magnet_offset_mm)) <= s.goal_tolerance_mm:
        return "at goal"
    return None


def _hold(arm: ArmState, t_s: float, why: str) -> ControlOutput:
    return ControlOutput(MagnetCommand(arm.position_mm, arm.axis, 0.0, t_s), 0.0, f"hold: {why}")


# --------------------------------------------------------------------------- baseline


class PurePursuit:
    """Baseline: head for the route point one look-ahead ahead, at the cruise speed."""

    name = "pursuit"

    def __init__(self, actuation: Actuation) -> None:
        self.act = actuation

    def reset(self) -> None:
        return None

    def __call__(self, est: Estimate, route: Route, arm: ArmState, t_s: float) -> ControlOutput:
        t0 = time.perf_counter()
        why = stop_reason(est, route, self.act)
        if why:
            return _hold(arm, t_s, why)
        s = self.act.settings
        p = est.position_mm
        i, s_here, _ = _progress(route, p, floor_normal(s.magnet_offset_mm))
        remaining = route.length_mm - s_here
        j = int(np.searchsorted(route.arc_length_mm, s_here + s.lookahead_mm))
        target = route.points_mm[min(j, len(route.points_mm) - 1)]
        v_cap = self.act.max_speed_mm_s(float(np.linalg.norm(np.asarray(s.magnet_offset_mm))))
        v = _unit(target - p) * _target_speed(s, remaining, v_cap)
        n_h, f = self.act.field_for_velocity(v, current_field_axis(p, arm), floor_normal(s.magnet_offset_mm))
        cmd, info = self.act.command(p, arm, n_h, f, t_s)
        return ControlOutput(cmd, 1e3 * (time.perf_counter() - t0), "ok", v, info)


# --------------------------------------------------------------------------- cascaded MPC


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the MPCs (scaled units: mm, mm/s, Hz, rad).

    Attributes
    ----------
    horizon : int
        Steps N on the horizon.
    q_track, r_vel, s_dvel, rho_slack : float
        Weights: tracking error (1/mm^2), velocity (s^2/mm^2), velocity change, lateral slack.
    solver : str
        QP solver of the cascaded MPC ("qrqp" or "osqp"); NLP solver of the full MPC
        ("ipopt" or "sqp" for one SQP iteration with qrqp, real-time iteration).
    """

    horizon: int = 20
    q_track: float = 1.0
    r_vel: float = 0.002
    s_dvel: float = 0.02
    rho_slack: float = 1000.0
    solver: str = "qrqp"

    def __post_init__(self) -> None:
        if self.horizon < 2:
            raise SettingsError("horizon must be >= 2")
        if min(self.q_track, self.r_vel, self.s_dvel, self.rho_slack) < 0:
            raise SettingsError("MPC weights must be non-negative")


# 14 directions: a polytope inside which |v| <= v_max holds approximately (outer facets at v_max).
_DIRS = np.vstack(
    [np.eye(3), -np.eye(3), np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) / math.sqrt(3)]
)


class CascadedMPC:
    """QP over the robot's velocities on a horizon, then the actuation map (the default ``mpc``).

    Sparse formulation with variables v_0..v_{N-1} (mm/s), p_1..p_N (mm) and lateral slacks:
    dynamics p_{k+1} = p_k + dt v_k; cost: tracking of route points spaced by the planned
    speed, velocity and velocity-change penalties, slack penalty; constraints: polytope
    speed bound (motor limit and gamma x step-out at the magnet distance) and the lateral
    corridor |n.(p - ref)| <= lumen radius - robot radius - margin + slack in two normal
    directions. The sparsity is fixed, so one CasADi conic solver is built once.
    """

    name = "mpc"

    def __init__(self, actuation: Actuation, settings: MPCSettings | None = None) -> None:
        self.act = actuation
        self.cfg = settings or MPCSettings()
        c = self.cfg
        N = self.N = c.horizon
        dt = actuation.settings.period_s
        nv, npos = 3 * N, 3 * N
        self._nz = nz = nv + npos + N
        D = np.eye(nv) - np.eye(nv, k=-3)
        H = np.zeros((nz, nz))
        H[:nv, :nv] = 2 * (c.r_vel * np.eye(nv) + c.s_dvel * D.T @ D)
        # The robot rests on the wall the load presses it on (floor normal n): its offset along
        # n is set by gravity and the pull, not by the controller, so tracking is in the plane
        # normal to n, and the lateral corridor is the in-plane one.
        self._n_floor = floor_normal(actuation.settings.magnet_offset_mm)
        Pn = np.eye(3) - np.outer(self._n_floor, self._n_floor)
        self._Pn = Pn
        H[nv : nv + npos, nv : nv + npos] = 2 * c.q_track * np.kron(np.eye(N), Pn)
        H[nv + npos :, nv + npos :] = 2 * c.rho_slack * np.eye(N)
        self._H = ca.sparsify(ca.DM(H))
        # Constraint matrix: dynamics (3N), speed polytope (14N), lateral (2N).
        rows = 3 * N + 14 * N + 2 * N
        A = np.zeros((rows, nz))
        for k in range(N):
            for j in range(3):
                r = 3 * k + j
                A[r, nv + 3 * k + j] = 1.0
                A[r, 3 * k + j] = -dt
                if k > 0:
                    A[r, nv + 3 * (k - 1) + j] = -1.0
        A[3 * N : 3 * N + 14 * N, :nv] = np.kron(np.eye(N), _DIRS)
        self._lat0 = 3 * N + 14 * N
        for k in range(N):
            for m in range(2):
                r = self._lat0 + 2 * k + m
                A[r, nv + 3 * k : nv + 3 * k + 3] = 1.0  # pattern; values set per solve
                A[r, nv + npos + k] = -1.0
        self._A_base = A
        self._A_sp = ca.sparsify(ca.DM(A)).sparsity()
        opts: dict[str, Any] = {"error_on_fail": False}
        if c.solver == "qrqp":
            opts.update(print_iter=False, print_header=False, print_info=False)
        elif c.solver == "osqp":
            opts.update(verbose=False, osqp={"verbose": False, "eps_abs": 1e-5, "eps_rel": 1e-5, "polish": True})
        else:
            raise SettingsError(f"cascaded MPC solver must be 'qrqp' or 'osqp', got {c.solver!r}")
        self._qp = ca.conic("cmpc", c.solver, {"h": self._H.sparsity(), "a": self._A_sp}, opts)
        self._nv, self._npos = nv, npos
        # Column-major (CCS) order of the nonzeros, as CasADi stores them.
        colind = np.array(self._A_sp.colind(), dtype=np.int64)
        self._A_rows = np.array(self._A_sp.row(), dtype=np.int64)
        self._A_cols = np.repeat(np.arange(self._A_sp.size2()), np.diff(colind))
        self._prev: FloatArray | None = None
        self.failures = 0

    def reset(self) -> None:
        self._prev = None
        self.failures = 0

    def __call__(self, est: Estimate, route: Route, arm: ArmState, t_s: float) -> ControlOutput:
        t0 = time.perf_counter()
        why = stop_reason(est, route, self.act)
        if why:
            return _hold(arm, t_s, why)
        s = self.act.settings
        p0 = est.position_mm
        N, nv, npos = self.N, self._nv, self._npos
        ra, R, T, W, _, v_cap = horizon_reference(self.act, route, p0, N)
        c = self.cfg
        g = np.zeros(self._nz)
        g[nv : nv + npos] = -2 * c.q_track * (R @ self._Pn).ravel()
        v_prev = self._prev[:3] if self._prev is not None else est.velocity_mm_s
        g[:3] = -2 * c.s_dvel * v_prev
        A = self._A_base.copy()
        lba = np.full(A.shape[0], -np.inf)
        uba = np.zeros(A.shape[0])
        lba[: 3 * N] = uba[: 3 * N] = 0.0
        lba[:3] = uba[:3] = p0  # p_1 - dt v_0 = p_0
        uba[3 * N : 3 * N + 14 * N] = v_cap
        # In-plane unit normal to the tangent at each reference point (plane normal to the floor normal).
        n1 = np.cross(self._n_floor[None, :], T)
        bad = np.linalg.norm(n1, axis=1) < 1e-6
        n1[bad] = np.cross(T[bad], [1.0, 0.0, 0.0])
        n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
        for k in range(N):
            base = self._lat0 + 2 * k
            for m, n in enumerate((n1[k], -n1[k])):
                A[base + m, nv + 3 * k : nv + 3 * k + 3] = n
                uba[base + m] = W[k] + float(n @ R[k])
        lbx = np.concatenate([np.full(nv, -v_cap), np.full(npos, -np.inf), np.zeros(N)])
        ubx = np.concatenate([np.full(nv, v_cap), np.full(npos, np.inf), np.full(N, np.inf)])
        if self._prev is not None:
            x0 = np.concatenate(
                [
                    self._prev[3:nv],
                    self._prev[nv - 3 : nv],
                    self._prev[nv + 3 : nv + npos],
                    self._prev[nv + npos - 3 : nv + npos],
                    np.zeros(N),
                ]
            )
        else:
            x0 = np.concatenate([np.zeros(nv), np.tile(p0, N), np.zeros(N)])
        A_dm = ca.DM(self._A_sp, A[self._A_rows, self._A_cols])
        try:
            sol = self._qp(h=self._H, g=g, a=A_dm, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=x0)
            stats = self._qp.stats()
        except RuntimeError as exc:  # CasADi raises on ill-posed input: a failure, never a crash
            sol, stats = None, {"success": False, "return_status": str(exc).strip().splitlines()[-1][:120]}
        ok = bool(stats.get("success", False)) and sol is not None
        if not ok:
            self.failures += 1
            self._prev = None
            return ControlOutput(
                MagnetCommand(arm.position_mm, arm.axis, 0.0, t_s),
                1e3 * (time.perf_counter() - t0),
                f"fallback: QP {stats.get('return_status', 'failed')}, magnet held, rotation stopped",
            )
        x = np.array(sol["x"]).ravel()  # type: ignore[index]
        self._prev = x[: nv + npos].copy()
        v = x[:3]
        n_h, f = self.act.field_for_velocity(v, current_field_axis(p0, arm), floor_normal(s.magnet_offset_mm))
        cmd, info = self.act.command(p0, arm, n_h, f, t_s)
        info["v_cap_mm_s"] = v_cap
        info["qp_iterations"] = stats.get("iter_count")
        return ControlOutput(cmd, 1e3 * (time.perf_counter() - t0), "ok", v, info)


class StepwiseBead:
    """Bead mode: one straight move of the route at a time, as the seed solved its maze.

    The inner controller tracks the current move's segment; the move ends when the bead is
    within the goal tolerance of its end point, and the next one starts from there.
    """

    name = "stepwise"

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.move = 0
        self._sub: Route | None = None

    def reset(self) -> None:
        self.move = 0
        self._sub = None
        self.inner.reset()

    def _segment(self, route: Route, k: int) -> Route:
        a, b = route.moves_mm[k], route.moves_mm[k + 1]
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / 0.5)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        pts = a + t * (b - a)
        # Lumen radius along the move: from the route points nearest to it.
        d = np.linalg.norm(route.points_mm[None, :, :] - pts[:, None, :], axis=2)
        rad = route.radius_mm[np.argmin(d, axis=1)]
        arc = np.linalg.norm(pts - a, axis=1)
        tan = np.repeat(_unit(b - a)[None], n, axis=0)
        return Route(pts, rad, arc, tan, np.zeros(n), np.array([a, b]), route.robot_radius_mm, route.margin_mm)

    def __call__(self, est: Estimate, route: Route, arm: ArmState, t_s: float) -> ControlOutput:
        last = len(route.moves_mm) - 2
        tol = self.inner.act.settings.goal_tolerance_mm  # type: ignore[attr-defined]
        while (
            self.move <= last
            and float(np.linalg.norm(est.position_mm - route.moves_mm[self.move + 1])) <= tol
            and self.move < last
        ):
            self.move += 1
            self._sub = None
            self.inner.reset()
        if self._sub is None:
            self._sub = self._segment(route, min(self.move, last))
        out = self.inner(est, self._sub, arm, t_s)
        out.info["move"] = self.move + 1
        return out


def make_controller(
    name: str,
    robot: RobotParams,
    limits: ArmLimits,
    magnet_moment_A_m2: float,
    settings: ControlSettings | None = None,
    mpc: MPCSettings | None = None,
) -> Controller:
    """A controller by name: "mpc" (cascaded, default), "nmpc", "pursuit"; beads get stepwise moves."""
    cs = settings or ControlSettings()
    act = Actuation(robot, limits, cs, magnet_moment_A_m2)
    inner: Controller
    if name == "mpc":
        inner = CascadedMPC(act, mpc)
    elif name == "pursuit":
        inner = PurePursuit(act)
    elif name == "nmpc":
        from autonav.control.mpc import NonlinearMPC

        inner = NonlinearMPC(act, mpc)
    else:
        raise SettingsError(f"unknown controller {name!r} (mpc, nmpc, pursuit)")
    return StepwiseBead(inner) if robot.kind == "bead" else inner
