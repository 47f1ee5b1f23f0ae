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
        Deceleration used to slow down before the goal (and before a turn), mm/s^2.
    turn_share : float
        Share of the arm's axis rate the route's turns may use when the speed profile is
        planned (:func:`~autonav.control.reference.turn_speed_mm_s`), in (0, 1]; the rest is
        left for correcting errors.
    turn_window_mm : float
        Half-length of the stretch of route over which a turn is measured, mm.
    bead_path : str
        How a rolling bead follows its route: "route" (the route itself, slowed for its turns,
        as a helix does) or "stepwise" (one straight move at a time, as the seed's operator
        solved its maze: each corner is turned on the spot, and overshot at speed).
    climb_gain_1_s : float
        Gain of the climb observer (:class:`~autonav.control.observer.ClimbObserver`), 1/s:
        how fast the speed the robot loses on a sloped wall is made up for (0: off).
    climb_boost_max_mm_s : float
        The most speed the climb observer may add, mm/s.
    climb_slope_deg : float
        A wall tilted from the support plane by more than this is a slope, degrees.
    """

    period_s: float = 1.0 / 15.0
    speed_mm_s: float = 8.0
    gamma: float = 0.75
    magnet_offset_mm: tuple[float, float, float] = (0.0, 0.0, -150.0)
    goal_tolerance_mm: float = 1.5
    lookahead_mm: float = 4.0
    accel_mm_s2: float = 20.0
    turn_share: float = 0.6
    turn_window_mm: float = 2.0
    bead_path: str = "route"
    climb_gain_1_s: float = 2.0
    climb_boost_max_mm_s: float = 6.0
    climb_slope_deg: float = 5.0

    def __post_init__(self) -> None:
        if not (0 < self.period_s <= 1.0):
            raise SettingsError(f"period_s must be in (0, 1] s, got {self.period_s}")
        if self.speed_mm_s <= 0 or not (0 < self.gamma <= 1):
            raise SettingsError("speed_mm_s must be positive and gamma in (0, 1]")
        if self.goal_tolerance_mm <= 0 or self.lookahead_mm <= 0 or self.accel_mm_s2 <= 0:
            raise SettingsError("goal_tolerance_mm, lookahead_mm and accel_mm_s2 must be positive")
        if self.bead_path not in ("route", "stepwise"):
            raise SettingsError(f"bead_path must be 'route' or 'stepwise', got {self.bead_path!r}")
        if not (0 < self.turn_share <= 1) or not (0 < self.turn_window_mm <= 100):
            raise SettingsError(
                f"turn_share must be in (0, 1] and turn_window_mm in (0, 100] mm, got {self.turn_share}, {self.turn_window_mm}"
            )
        if not (0 <= self.climb_gain_1_s <= 50) or not (0 <= self.climb_boost_max_mm_s <= 100):
            raise SettingsError(
                "climb_gain_1_s must be in [0, 50] 1/s and climb_boost_max_mm_s in [0, 100] mm/s, "
                f"got {self.climb_gain_1_s}, {self.climb_boost_max_mm_s}"
            )
        if not (0 < self.climb_slope_deg < 90):
            raise SettingsError(f"climb_slope_deg must be in (0, 90) degrees, got {self.climb_slope_deg}")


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
