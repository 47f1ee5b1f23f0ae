"""Settings of the control stages (scaled units: mm, mm/s, Hz, rad)."""

from __future__ import annotations

from dataclasses import dataclass

from autonav.errors import SettingsError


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
