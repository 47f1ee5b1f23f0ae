"""Full nonlinear MPC in CasADi, as an actuator: magnet pose, spin axis and signed frequency on one horizon.

The model is the shared physics evaluated on CasADi symbols, not a second copy: the
locomotion model (:mod:`autonav.control.locomotion`: v = f (a n_h + b n_h x n_contact)) with
n_h the field axis the magnet's axis produces at the robot (:mod:`autonav.control.magnetics`);
the magnet moves with the commanded velocity and its axis turns with the commanded angular
rate. The contact normal is a parameter (zeros: no contact).

The reference is the arbitrated motion (:class:`~autonav.messages.DesiredMotion`): its
horizon points, or, for a motion without a horizon, the straight line its velocity draws.
Path following is a contouring formulation with a progress variable s along that reference
(parameters), so one NLP serves every route, segment and blend.
Variables are scaled (mm, mm/s, Hz, rad/s). Solvers: warm-started ipopt, or one SQP
iteration per period with qrqp (real-time iteration) after an ipopt cold start.
"""

from __future__ import annotations

import math
import time
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from autonav.control import magnetics as mg
from autonav.control.actuation import ActuationMap, hold_command
from autonav.control.arm import ArmState
from autonav.control.locomotion import velocity_mm_s
from autonav.control.reference import unit
from autonav.control.settings import MPCSettings
from autonav.messages import Actuation, Contact, ControlStatus, DesiredMotion, Estimate, MagnetCommand

FloatArray = NDArray[np.float64]
NX, NU = 10, 8  # x = [p_s(3), p_m(3), n_a(3), s]; u = [v_m(3), w(3), f, v_s]


NO_CORRIDOR_MM = 1e3  # the corridor of a reference without one: no lateral bound


class NonlinearMPC:
    """The full NMPC actuator (``"nmpc"``); see the module docstring."""

    name = "nmpc"

    def __init__(self, actuation: ActuationMap, settings: MPCSettings | None = None) -> None:
        self.act = actuation
        self.cfg = settings or MPCSettings(solver="ipopt")
        if self.cfg.solver not in ("ipopt", "sqp"):
            self.cfg = MPCSettings(**{**self.cfg.__dict__, "solver": "ipopt"})
        s = actuation.settings
        lim = actuation.limits
        rb = actuation.robot
        N = self.N = self.cfg.horizon
        dt = s.period_s
        # Step-out bound |f| <= gamma * K / r^3 (r in mm): K = |m_r| mu0 |m_a| / (4 pi c_eff 2 pi) * 1e9.
        if rb.kind == "helix":
            K = (
                rb.moment_A_m2
                * mg.MU0
                * actuation.magnet_moment_A_m2
                / (4 * math.pi)
                / (2 * math.pi * rb.rot_drag_N_m_s)
                * 1e9
            )
        else:
            K = 1e30
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        n_c = ca.SX.sym("n_c", 3)
        ps, pm, na, sprog = x[0:3], x[3:6], x[6:9], x[9]
        vm, w, f, vs = u[0:3], u[3:6], u[6], u[7]
        n_h = mg.field_axis_for_magnet_axis((ps - pm) * 1e-3, na)
        v_robot = ca.vertcat(*velocity_mm_s(actuation.locomotion, n_h, n_c, f))
        na_next = na + dt * ca.cross(w, na)
        x_next = ca.vertcat(ps + dt * v_robot, pm + dt * vm, na_next / ca.norm_2(na_next), sprog + dt * vs)
        F = ca.Function("F", [x, u, n_c], [x_next])
        self.F = F
        # Decision variables and parameters.
        X = ca.SX.sym("X", NX, N + 1)
        U = ca.SX.sym("U", NU, N)
        E = ca.SX.sym("E", N)
        P_x0 = ca.SX.sym("x0", NX)
        P_R = ca.SX.sym("R", 3, N)
        P_T = ca.SX.sym("T", 3, N)
        P_sig = ca.SX.sym("sig", N)
        P_W = ca.SX.sym("W", N)
        P_v = ca.SX.sym("vref", N)
        P_f0 = ca.SX.sym("f0")
        P_n = ca.SX.sym("n_contact", 3)
        c = self.cfg
        J: Any = 0
        g: list[Any] = [X[:, 0] - P_x0]
        lbg: list[Any] = [np.zeros(NX)]
        ubg: list[Any] = [np.zeros(NX)]
        f_prev: Any = P_f0
        r_max = 400.0
        r_min = max(lim.min_distance_mm, 20.0)
        step_out_binds = s.gamma * K / r_max**3 < lim.max_frequency_hz
        z_keep = float(lim.keepout_lo_mm[2] - lim.min_distance_mm)
        for k in range(N):
            xk, uk = X[:, k], U[:, k]
            g.append(X[:, k + 1] - F(xk, uk, P_n))
            lbg.append(np.zeros(NX))
            ubg.append(np.zeros(NX))
            xn = X[:, k + 1]
            e = xn[0:3] - (P_R[:, k] + P_T[:, k] * (xn[9] - P_sig[k]))
            el = ca.dot(P_T[:, k], e)
            ec = e - el * P_T[:, k]
            J += c.q_track * (10 * ca.sumsqr(ec) + el**2) + 0.05 * (uk[7] - P_v[k]) ** 2
            J += (
                c.r_vel * (ca.sumsqr(uk[0:3]) * 0.01 + 100 * ca.sumsqr(uk[3:6]))
                + 0.001 * (uk[6] - f_prev) ** 2
                + c.rho_slack * E[k] ** 2
            )
            # The magnet's preferred place (the placement loop of the cascade, here in the cost).
            J += 1e-3 * ca.sumsqr(xn[3:6] - xn[0:3] - ca.DM(np.asarray(s.magnet_offset_mm, float)))
            f_prev = uk[6]
            # Squared distances in units of (100 mm)^2 keep the constraint Jacobian well scaled.
            d2 = ca.sumsqr(xn[0:3] - xn[3:6]) / 1e4
            g += [
                ca.sumsqr(ec) - E[k],
                d2,
                ca.sumsqr(uk[0:3]) / 1e4,
                ca.sumsqr(uk[3:6]),
                ca.sumsqr(xn[3:6] - ca.DM(lim.base_mm)) / 1e4,
            ]
            lbg += [
                np.array([-np.inf]),
                np.array([(r_min / 100) ** 2]),
                np.array([-np.inf]),
                np.array([-np.inf]),
                np.array([-np.inf]),
            ]
            ubg += [
                ca.vertcat(P_W[k] ** 2),
                np.array([(r_max / 100) ** 2]),
                np.array([(0.9 * lim.max_speed_mm_s / 100) ** 2]),
                np.array([(0.9 * lim.max_axis_rate_rad_s) ** 2]),
                np.array([(lim.reach_mm * 0.999 / 100) ** 2]),
            ]
            if step_out_binds:
                # |f| <= gamma f_so(r), f_so = K / r^3:  f^2 (r / 100 mm)^6 <= (gamma K / 100^3)^2.
                g.append(uk[6] ** 2 * d2**3)
                lbg.append(np.array([-np.inf]))
                ubg.append(np.array([(s.gamma * K / 1e6) ** 2]))
        z = ca.vertcat(ca.vec(X), ca.vec(U), E)
        p = ca.vertcat(P_x0, ca.vec(P_R), ca.vec(P_T), P_sig, P_W, P_v, P_f0, P_n)
        nz = z.shape[0]
        lbz = np.full(nz, -np.inf)
        ubz = np.full(nz, np.inf)
        nXv = NX * (N + 1)
        for k in range(N + 1):
            ubz[NX * k + 5] = z_keep  # magnet z below the keep-out box (conservative half-space)
        for k in range(N):
            base = nXv + NU * k
            lbz[base + 6], ubz[base + 6] = -lim.max_frequency_hz, lim.max_frequency_hz
            lbz[base + 7], ubz[base + 7] = 0.0, 2 * s.speed_mm_s
        lbz[nXv + NU * N :] = 0.0
        self._lbz, self._ubz = lbz, ubz
        self._lbg = np.concatenate([np.asarray(v, float).ravel() for v in lbg])
        # ubg holds a symbolic W^2 row per stage: build it as a function of the parameters.
        ubg_sym = ca.vertcat(*[ca.DM(v) if not isinstance(v, ca.SX) else v for v in ubg])
        self._ubg_p = ca.Function("ubg", [p], [ubg_sym])  # the lateral rows' bound depends on W
        g_all = ca.vertcat(*g)
        nlp: dict[str, Any] = {"x": z, "p": p, "f": J, "g": g_all}
        self._g_fn = ca.Function("g", [z, p], [g_all])
        self._nz, self._np = nz, p.shape[0]
        self._nXv = nXv
        ip_opts: dict[str, Any] = {
            "ipopt.print_level": 0,
            "print_time": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": 80,
            "ipopt.tol": 1e-4,
            "ipopt.acceptable_tol": 1e-3,
            "ipopt.warm_start_init_point": "yes",
            "error_on_fail": False,
        }
        self._ipopt = ca.nlpsol("nmpc_ipopt", "ipopt", nlp, ip_opts)
        self._sqp = None
        if self.cfg.solver == "sqp":
            sqp_opts: dict[str, Any] = {
                "qpsol": "qrqp",
                "max_iter": 1,
                # The exact Lagrangian Hessian is indefinite here; regularize it so the QP is convex.
                "convexify_strategy": "regularize",
                "convexify_margin": 1e-4,
                "print_header": False,
                "print_iteration": False,
                "print_time": False,
                "print_status": False,
                "error_on_fail": False,
                "qpsol_options": {
                    "print_iter": False,
                    "print_header": False,
                    "print_info": False,
                    "error_on_fail": False,
                },
            }
            self._sqp = ca.nlpsol("nmpc_rti", "sqpmethod", nlp, sqp_opts)
        self._warm: dict[str, Any] | None = None
        self._f_last = 0.0
        self.failures = 0
        self.last_solver = ""

    def reset(self) -> None:
        self._warm = None
        self._f_last = 0.0
        self.failures = 0

    def _params(
        self, motion: DesiredMotion, est: Estimate, arm: ArmState, contact: Contact
    ) -> tuple[FloatArray, FloatArray]:
        """NLP parameters from the motion: the reference's points, tangents, arc lengths, corridor, speeds."""
        dt = self.act.settings.period_s
        N = self.N
        p0 = est.position_mm
        H = np.asarray(motion.horizon_mm)
        if len(H) >= N:
            R = H[:N]
            W = np.asarray(motion.corridor_mm)[:N] if len(motion.corridor_mm) >= N else np.full(N, NO_CORRIDOR_MM)
        else:  # no horizon: the straight line the velocity draws
            R = p0 + np.outer(dt * np.arange(1, N + 1), np.asarray(motion.velocity_mm_s))
            W = np.full(N, NO_CORRIDOR_MM)
        seg = np.diff(np.vstack([p0, R]), axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        ra = np.cumsum(seg_len)
        T = np.array([unit(v) for v in seg])
        still = seg_len < 1e-9  # a stop on the horizon: keep the previous direction
        for k in np.flatnonzero(still):
            T[k] = T[k - 1] if k > 0 else unit(np.asarray(motion.velocity_mm_s))
        vref = seg_len / dt
        x0 = np.concatenate([p0, arm.position_mm, arm.axis, [0.0]])
        n_c = np.zeros(3) if contact.support_normal is None else np.asarray(contact.support_normal)
        p = np.concatenate([x0, R.T.ravel(order="F"), T.T.ravel(order="F"), ra, W, vref, [self._f_last], n_c])
        return p, x0

    def _initial_guess(self, x0: FloatArray, p: FloatArray) -> FloatArray:
        """Cold start: hold the magnet, no spin, progress at the planned speed."""
        N = self.N
        X = np.tile(x0, (N + 1, 1))
        U = np.zeros((N, NU))
        U[:, 7] = p[NX + 6 * N + 2 * N : NX + 6 * N + 3 * N]
        n_c = p[-3:]
        for k in range(N):
            X[k + 1] = np.array(self.F(X[k], U[k], n_c)).ravel()
        return np.concatenate([X.ravel(), U.ravel(), np.zeros(N)])

    def __call__(self, motion: DesiredMotion, est: Estimate, arm: ArmState, contact: Contact, t_s: float) -> Actuation:
        t0 = time.perf_counter()
        if motion.status is not ControlStatus.OK:
            self._warm = None
            self._f_last = 0.0
            return Actuation(hold_command(arm, t_s, self.act.limits), motion.status, motion.detail)
        p, x0 = self._params(motion, est, arm, contact)
        ubg = np.array(self._ubg_p(p)).ravel()
        N = self.N
        if self._warm is None:
            solver = self._ipopt
            z0 = self._initial_guess(x0, p)
            args: dict[str, Any] = {"x0": z0}
        else:
            solver = self._sqp if self._sqp is not None else self._ipopt
            args = dict(self._warm)
        try:
            sol = solver(p=p, lbx=self._lbz, ubx=self._ubz, lbg=self._lbg, ubg=ubg, **args)
            st = solver.stats()
        except RuntimeError as exc:  # a failure, never a crash
            sol = {"x": ca.DM.nan(self._nz)}
            st = {"success": False, "return_status": str(exc).strip().splitlines()[-1][:120]}
        ok = bool(st.get("success", False)) or (
            solver is self._sqp and st.get("return_status") in ("Maximum_Iterations_Exceeded", "SOLVE_SUCCEEDED")
        )
        self.last_solver = "ipopt" if solver is self._ipopt else "sqp"
        z = np.array(sol["x"]).ravel()
        if not ok or not np.all(np.isfinite(z)):
            self.failures += 1
            self._warm = None
            self._f_last = 0.0
            return Actuation(
                hold_command(arm, t_s, self.act.limits),
                ControlStatus.FALLBACK,
                f"{self.last_solver} {st.get('return_status', 'failed')}, magnet held, rotation stopped",
                1e3 * (time.perf_counter() - t0),
            )
        nXv = self._nXv
        X = z[:nXv].reshape(N + 1, NX)
        U = z[nXv : nXv + NU * N].reshape(N, NU)
        # Shift for the next warm start (the progress variable restarts at 0 from the new state).
        Xs = np.vstack([X[1:], X[-1:]])
        Xs[:, 9] -= X[1, 9]
        Us = np.vstack([U[1:], U[-1:]])
        zs = np.concatenate([Xs.ravel(), Us.ravel(), np.concatenate([z[nXv + NU * N + 1 :], [0.0]])])
        self._warm = {"x0": zs, "lam_x0": np.array(sol["lam_x"]).ravel(), "lam_g0": np.array(sol["lam_g"]).ravel()}
        f = float(U[0, 6])
        self._f_last = f
        pos = self.act.limits.project_workspace(X[1, 3:6])
        axis = unit(X[1, 6:9])
        cmd = MagnetCommand(pos, axis, f, t_s)
        return Actuation(
            cmd,
            ControlStatus.OK,
            "",
            1e3 * (time.perf_counter() - t0),
            {"solver": self.last_solver, "iterations": st.get("iter_count")},
        )
