"""The cascaded MPC policy (``"mpc"``, the default): a CasADi QP over the robot's velocities on a horizon.

Its plan (velocities and positions on the horizon) goes to the arbiter and the actuation map;
with the NMPC as actuator the positions are the NMPC's reference.
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from autonav.control.actuation import ActuationMap
from autonav.control.arm import ArmState
from autonav.control.reference import horizon_reference, stop_reason
from autonav.control.settings import MPCSettings
from autonav.errors import SettingsError
from autonav.messages import Contact, ControlStatus, DesiredMotion, Estimate, Route

FloatArray = NDArray[np.float64]


# 14 directions: a polytope inside which |v| <= v_max holds approximately (outer facets at v_max).
_DIRS = np.vstack(
    [np.eye(3), -np.eye(3), np.array([[a, b, c] for a in (-1, 1) for b in (-1, 1) for c in (-1, 1)]) / math.sqrt(3)]
)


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
    step); without contact tracking is in 3-D and the corridor is a tube (four rows). The
    sparsity is fixed, so one CasADi conic solver is built once; the tracking Hessian is
    rebuilt only when the contact normal changes.
    """

    name = "mpc"

    def __init__(self, actuation: ActuationMap, settings: MPCSettings | None = None) -> None:
        self.settings = actuation.settings
        self.v_cap = actuation.max_speed_mm_s()
        self.cfg = settings or MPCSettings()
        c = self.cfg
        N = self.N = c.horizon
        dt = actuation.settings.period_s
        nv, npos = 3 * N, 3 * N
        self._nz = nz = nv + npos + N
        D = np.eye(nv) - np.eye(nv, k=-3)
        H = np.zeros((nz, nz))
        H[:nv, :nv] = 2 * (c.r_vel * np.eye(nv) + c.s_dvel * D.T @ D)
        H[nv + npos :, nv + npos :] = 2 * c.rho_slack * np.eye(N)
        self._H_base = H
        # Structural pattern with full 3x3 position blocks, whatever the normal; values per normal.
        pattern = H.copy()
        pattern[nv : nv + npos, nv : nv + npos] = np.kron(np.eye(N), np.ones((3, 3)))
        self._H_sp = ca.sparsify(ca.DM(pattern)).sparsity()
        h_col = np.array(self._H_sp.colind(), dtype=np.int64)
        self._H_rows = np.array(self._H_sp.row(), dtype=np.int64)
        self._H_cols = np.repeat(np.arange(self._H_sp.size2()), np.diff(h_col))
        self._H_cache: dict[tuple[float, ...] | None, tuple[Any, FloatArray]] = {}
        # Constraint matrix: dynamics (3N), speed polytope (14N), lateral (4N).
        rows = 3 * N + 14 * N + 4 * N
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
            for m in range(4):
                r = self._lat0 + 4 * k + m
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
        self._qp = ca.conic("cmpc", c.solver, {"h": self._H_sp, "a": self._A_sp}, opts)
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

    def _tracking(self, normal: FloatArray | None) -> tuple[Any, FloatArray]:
        """The Hessian and the in-plane projector for a contact normal (None: 3-D tracking)."""
        key = None if normal is None else tuple(float(x) for x in normal)
        hit = self._H_cache.get(key)
        if hit is None:
            Pn = np.eye(3) if normal is None else np.eye(3) - np.outer(normal, normal)
            H = self._H_base.copy()
            nv, npos = self._nv, self._npos
            H[nv : nv + npos, nv : nv + npos] = 2 * self.cfg.q_track * np.kron(np.eye(self.N), Pn)
            hit = (ca.DM(self._H_sp, H[self._H_rows, self._H_cols]), Pn)
            if len(self._H_cache) > 256:  # a vessel's normals vary continuously: keep the cache bounded
                self._H_cache.clear()
            self._H_cache[key] = hit
        return hit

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
        _, R, T, W, _ = horizon_reference(s, v_cap, route, p0, N, n_c)
        c = self.cfg
        H, Pn = self._tracking(n_c)
        g = np.zeros(self._nz)
        g[nv : nv + npos] = -2 * c.q_track * (R @ Pn).ravel()
        v_prev = self._prev[:3] if self._prev is not None else est.velocity_mm_s
        g[:3] = -2 * c.s_dvel * v_prev
        A = self._A_base.copy()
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
        n2 = np.cross(T, n1)
        for k in range(N):
            base = self._lat0 + 4 * k
            for m, n in enumerate((n1[k], -n1[k], n2[k], -n2[k])):
                A[base + m, nv + 3 * k : nv + 3 * k + 3] = n
                # In contact the out-of-plane rows are inactive: the wall, not the corridor, sets that offset.
                uba[base + m] = np.inf if (m >= 2 and n_c is not None) else W[k] + float(n @ R[k])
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
            sol = self._qp(h=H, g=g, a=A_dm, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=x0)
            stats = self._qp.stats()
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
