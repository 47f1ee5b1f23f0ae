"""The cascaded MPC policy (``"mpc"``, the default): a CasADi QP over the robot's velocities on a horizon.

Its plan (velocities and positions on the horizon) goes to the arbiter and the actuation map;
with the NMPC as actuator the positions are the NMPC's reference.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from autonav.control.actuation import ActuationMap
from autonav.control.arm import ArmState
from autonav.control.reference import horizon_reference, stop_reason, turn_speed_mm_s
from autonav.control.settings import MPCSettings
from autonav.errors import SettingsError
from autonav.messages import Contact, ControlStatus, DesiredMotion, Estimate, Route

FloatArray = NDArray[np.float64]


# 14 directions: a polytope inside which |v| <= v_max holds approximately (outer facets at v_max).
_DIRS = np.vstack(
    [np.eye(3), -np.eye(3), np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) / math.sqrt(3)]
)


def _pattern_key(m: Any) -> bytes:
    sp = m.sparsity()
    return np.asarray(sp.colind(), dtype=np.int64).tobytes() + np.asarray(sp.row(), dtype=np.int64).tobytes()


@dataclass
class _QP:
    """One sparsity structure of the cascaded MPC's QP: its solver and how to fill it."""

    solver: Any
    lateral: int  # lateral rows per step
    A_base: FloatArray
    A_sp: Any
    A_rows: NDArray[np.int64]
    A_cols: NDArray[np.int64]
    lat_r: NDArray[np.int64]
    lat_c: NDArray[np.int64]


class CascadedMPC:
    """QP over the robot's velocities on a horizon (the default ``mpc`` policy).

    Sparse formulation with variables v_0..v_{N-1} (mm/s), p_1..p_N (mm) and lateral slacks:
    dynamics p_{k+1} = p_k + dt v_k; cost: tracking of route points spaced by the planned
    speed, velocity and velocity-change penalties, slack penalty; constraints: polytope
    speed bound (motor limit and gamma x step-out at the magnet distance) and the lateral
    corridor |n.(p - ref)| <= lumen radius - robot radius - margin + slack in the normal
    directions to the route. The robot rests on the wall the load presses it onto (contact
    normal n): its offset along n is set by gravity and the pull, not by the controller, so
    tracking is in the plane normal to n and the corridor is the in-plane one (two rows per
    step); without contact tracking is in 3-D and the corridor is a tube (four rows). One
    CasADi conic solver is built per sparsity structure (see :meth:`_problem`).
    """

    name = "mpc"

    def __init__(self, actuation: ActuationMap, settings: MPCSettings | None = None) -> None:
        self.settings = actuation.settings
        self.v_cap = actuation.max_speed_mm_s()
        self.turn_rate_rad_s = actuation.settings.turn_share * actuation.limits.max_axis_rate_rad_s
        self._turn: tuple[Route, Any, FloatArray] | None = None  # the last route, normal and turn speeds
        self.cfg = settings or MPCSettings()
        c = self.cfg
        if c.solver not in ("qrqp", "osqp"):
            raise SettingsError(f"cascaded MPC solver must be 'qrqp' or 'osqp', got {c.solver!r}")
        N = self.N = c.horizon
        self._dt = actuation.settings.period_s
        self._nv = self._npos = 3 * N
        self._nz = 3 * N + 3 * N + N
        self._lat0 = 3 * N + 14 * N
        self._problems: dict[tuple[int, bytes], _QP] = {}
        self._by_normal: dict[tuple[float, ...] | None, tuple[_QP, Any, FloatArray]] = {}
        self._prev: FloatArray | None = None
        self.failures = 0
        self._problem(np.array([0.0, 0.0, 1.0]))  # the flat phantom's problem, built up front

    def reset(self) -> None:
        self._prev = None
        self.failures = 0

    def _problem(self, normal: FloatArray | None) -> tuple[_QP, Any, FloatArray]:
        """The QP for a contact normal (None: 3-D tracking in a tube), built once per structure.

        In contact the position blocks of the Hessian are the in-plane projector and there are
        two lateral rows per step; without contact the projector is the identity and there are
        four. A solver is built for each sparsity pattern met (a flat floor's axis-aligned
        normal gives a sparser pattern than a vessel's), and the Hessian is rebuilt for each
        normal, the last few kept. Returns the problem, the Hessian and the in-plane projector.
        """
        nkey = None if normal is None else tuple(float(x) for x in normal)
        hit = self._by_normal.get(nkey)
        if hit is not None:
            return hit
        c, N, dt = self.cfg, self.N, self._dt
        nv, npos, nz = self._nv, self._npos, self._nz
        Pn = np.eye(3) if normal is None else np.eye(3) - np.outer(normal, normal)
        H = np.zeros((nz, nz))
        D = np.eye(nv) - np.eye(nv, k=-3)
        H[:nv, :nv] = 2 * (c.r_vel * np.eye(nv) + c.s_dvel * D.T @ D)
        H[nv : nv + npos, nv : nv + npos] = 2 * c.q_track * np.kron(np.eye(N), Pn)
        H[nv + npos :, nv + npos :] = 2 * c.rho_slack * np.eye(N)
        H_dm = ca.sparsify(ca.DM(H))
        L = 2 if normal is not None else 4
        key = (L, _pattern_key(H_dm))
        qp = self._problems.get(key)
        if qp is None:
            # Constraint matrix: dynamics (3N), speed polytope (14N), lateral (L N).
            A = np.zeros((3 * N + 14 * N + L * N, nz))
            for k in range(N):
                for j in range(3):
                    r = 3 * k + j
                    A[r, nv + 3 * k + j] = 1.0
                    A[r, 3 * k + j] = -dt
                    if k > 0:
                        A[r, nv + 3 * (k - 1) + j] = -1.0
            A[3 * N : 3 * N + 14 * N, :nv] = np.kron(np.eye(N), _DIRS)
            for k in range(N):
                for m in range(L):
                    r = self._lat0 + L * k + m
                    A[r, nv + 3 * k : nv + 3 * k + 3] = 1.0  # pattern; values set per solve
                    A[r, nv + npos + k] = -1.0
            A_sp = ca.sparsify(ca.DM(A)).sparsity()
            opts: dict[str, Any] = {"error_on_fail": False}
            if c.solver == "qrqp":
                opts.update(print_iter=False, print_header=False, print_info=False)
            else:
                opts.update(verbose=False, osqp={"verbose": False, "eps_abs": 1e-5, "eps_rel": 1e-5, "polish": True})
            solver = ca.conic(f"cmpc{len(self._problems)}", c.solver, {"h": H_dm.sparsity(), "a": A_sp}, opts)
            # Column-major (CCS) order of the nonzeros, as CasADi stores them.
            colind = np.array(A_sp.colind(), dtype=np.int64)
            qp = _QP(
                solver,
                L,
                A,
                A_sp,
                np.array(A_sp.row(), dtype=np.int64),
                np.repeat(np.arange(A_sp.size2()), np.diff(colind)),
                np.repeat(np.arange(self._lat0, self._lat0 + L * N), 3).reshape(L * N, 3),
                (nv + 3 * np.repeat(np.arange(N), L))[:, None] + np.arange(3)[None, :],
            )
            self._problems[key] = qp
        if len(self._by_normal) > 64:  # a vessel's normals vary continuously: keep the cache bounded
            self._by_normal.clear()
        self._by_normal[nkey] = (qp, H_dm, Pn)
        return self._by_normal[nkey]

    def _turn_speed(self, route: Route, normal: FloatArray | None) -> FloatArray:
        """The route's turn speeds in the contact plane (:func:`turn_speed_mm_s`), kept for the last route and normal."""
        key = None if normal is None else tuple(np.round(normal, 3))
        if self._turn is None or self._turn[0] is not route or self._turn[1] != key:
            s = self.settings
            v = turn_speed_mm_s(route, self.turn_rate_rad_s, s.accel_mm_s2, s.turn_window_mm, normal)
            self._turn = (route, key, v)
        return self._turn[2]

    def __call__(self, est: Estimate, route: Route, arm: ArmState, contact: Contact, t_s: float) -> DesiredMotion:
        t0 = time.perf_counter()
        s = self.settings
        n_c = contact.support_normal
        why = stop_reason(est, route, s, n_c)
        if why:
            return DesiredMotion.hold(t_s, why)
        p0 = est.position_mm
        N, nv, npos = self.N, self._nv, self._npos
        v_cap = self.v_cap
        _, R, T, W, _ = horizon_reference(s, v_cap, route, p0, N, n_c, self._turn_speed(route, n_c))
        c = self.cfg
        qp, H, Pn = self._problem(n_c)
        g = np.zeros(self._nz)
        g[nv : nv + npos] = -2 * c.q_track * (R @ Pn).ravel()
        v_prev = self._prev[:3] if self._prev is not None else est.velocity_mm_s
        g[:3] = -2 * c.s_dvel * v_prev
        A = qp.A_base.copy()
        lba = np.full(A.shape[0], -np.inf)
        uba = np.zeros(A.shape[0])
        lba[: 3 * N] = uba[: 3 * N] = 0.0
        lba[:3] = uba[:3] = p0  # p_1 - dt v_0 = p_0
        uba[3 * N : 3 * N + 14 * N] = v_cap
        # Unit normals to the tangent at each reference point: n1 in the contact plane, n2 out of it.
        ref_n = n_c if n_c is not None else np.array([0.0, 0.0, 1.0])
        n1 = np.cross(ref_n[None, :], T)
        bad = np.linalg.norm(n1, axis=1) < 1e-6
        n1[bad] = np.cross(T[bad], [1.0, 0.0, 0.0])
        n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
        # In contact only the in-plane rows: the wall, not the corridor, sets the offset along n.
        rows = [n1, -n1] if qp.lateral == 2 else [n1, -n1, np.cross(T, n1), -np.cross(T, n1)]
        normals = np.stack(rows, axis=1).reshape(qp.lateral * N, 3)  # row lat0 + L k + m
        A[qp.lat_r, qp.lat_c] = normals
        uba[self._lat0 : self._lat0 + qp.lateral * N] = np.repeat(W, qp.lateral) + np.einsum(
            "ij,ij->i", normals, np.repeat(R, qp.lateral, axis=0)
        )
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
        A_dm = ca.DM(qp.A_sp, A[qp.A_rows, qp.A_cols])
        try:
            sol = qp.solver(h=H, g=g, a=A_dm, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=x0)
            stats = qp.solver.stats()
        except RuntimeError as exc:  # CasADi raises on ill-posed input: a failure, never a crash
            sol, stats = None, {"success": False, "return_status": str(exc).strip().splitlines()[-1][:120]}
        ok = bool(stats.get("success", False)) and sol is not None
        if not ok:
            self.failures += 1
            self._prev = None
            return DesiredMotion(
                t_s,
                np.zeros(3),
                status=ControlStatus.FALLBACK,
                detail=f"QP {stats.get('return_status', 'failed')}, magnet held, rotation stopped",
                solve_ms=1e3 * (time.perf_counter() - t0),
            )
        x = np.array(sol["x"]).ravel()  # type: ignore[index]
        self._prev = x[: nv + npos].copy()
        return DesiredMotion(
            t_s,
            x[:3],
            horizon_mm=x[nv : nv + npos].reshape(N, 3),
            corridor_mm=W,
            solve_ms=1e3 * (time.perf_counter() - t0),
            info={"v_cap_mm_s": v_cap, "qp_iterations": stats.get("iter_count")},
        )
