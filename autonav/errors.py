"""Every error autonav raises on purpose.

Each class subclasses the built-in exception a caller would naturally catch
(``ValueError`` for bad input, ``RuntimeError`` for a failed computation), so
``except ValueError`` keeps working for users who do not import autonav's names.
"""

from __future__ import annotations

from collections.abc import Sequence


class AutonavError(Exception):
    """Base class of every autonav error."""


class WorldError(AutonavError, ValueError):
    """A world file is malformed or inconsistent.

    Parameters
    ----------
    file : str
        The world file (or mesh) that holds the problem.
    key : str
        Dotted TOML key, e.g. ``robot.diameter_mm``; empty for the whole file.
    problem : str
        What is wrong, in words.
    """

    def __init__(self, file: str, key: str, problem: str) -> None:
        self.file = str(file)
        self.key = key
        self.problem = problem
        where = f"{self.file}: [{key}]" if key else self.file
        super().__init__(f"{where} {problem}")


class UnknownWorldError(AutonavError, LookupError):
    """No world with this id or path exists."""


class MeshError(AutonavError, ValueError):
    """A mesh cannot be read or used."""


class NonWatertightMeshError(MeshError):
    """A mesh that must be closed has holes that cannot be closed."""


class SelfIntersectingMeshError(MeshError):
    """A mesh intersects itself, so its inside is not defined."""


class PointOutsideLumenError(AutonavError, ValueError):
    """A point that must lie inside the lumen lies outside it.

    Attributes
    ----------
    distance_mm : float
        Distance from the point to the lumen wall, mm.
    """

    def __init__(self, name: str, point_mm: Sequence[float], distance_mm: float) -> None:
        self.name = name
        self.point_mm = tuple(float(v) for v in point_mm)
        self.distance_mm = float(distance_mm)
        p = ", ".join(f"{v:.2f}" for v in self.point_mm)
        super().__init__(f"{name} ({p}) mm lies outside the lumen, {self.distance_mm:.2f} mm from the wall")


class NoRouteError(AutonavError, RuntimeError):
    """Start and goal lie in lumens that are not connected."""


class InfeasibleRouteError(AutonavError, RuntimeError):
    """A route exists but the robot does not fit through it.

    Attributes
    ----------
    position_mm : tuple of float
        The narrowest place on the best route, mm, twin frame.
    radius_mm : float
        Lumen radius there, mm.
    required_radius_mm : float
        Robot radius plus the clearance margin, mm.
    """

    def __init__(
        self,
        position_mm: Sequence[float],
        radius_mm: float,
        robot_radius_mm: float,
        required_radius_mm: float,
    ) -> None:
        self.position_mm = tuple(float(v) for v in position_mm)
        self.radius_mm = float(radius_mm)
        self.robot_radius_mm = float(robot_radius_mm)
        self.required_radius_mm = float(required_radius_mm)
        p = ", ".join(f"{v:.2f}" for v in self.position_mm)
        super().__init__(
            f"robot (radius {self.robot_radius_mm:.2f} mm, needs lumen radius >= "
            f"{self.required_radius_mm:.2f} mm) does not fit: narrowest place at ({p}) mm "
            f"has lumen radius {self.radius_mm:.2f} mm"
        )


class CommandLimitError(AutonavError, ValueError):
    """A magnet command is outside the arm, workspace or frequency limits."""


class ScriptError(AutonavError, ValueError):
    """A teleop script is malformed."""


class SettingsError(AutonavError, ValueError):
    """A settings dataclass got an invalid value."""


class CalibrationError(AutonavError, ValueError):
    """Calibration points are degenerate or give an implausible transform."""


class TrackingError(AutonavError, ValueError):
    """A measurement given to the tracker is unusable (non-finite, time going backwards)."""


class FrameError(AutonavError, ValueError):
    """A frame or image source is unusable (empty, wrong type, NaN, truncated, corrupt)."""


class Interrupted(KeyboardInterrupt):
    """A signal asked the process to stop (SIGINT or SIGTERM), raised by the CLI's handler.

    A ``KeyboardInterrupt``, so the loop's Ctrl-C path (stop the magnet, close the sinks,
    report) serves SIGTERM too.

    Attributes
    ----------
    signum : int
        The signal's number.
    """

    def __init__(self, signum: int) -> None:
        import signal

        self.signum = int(signum)
        self.signal_name = signal.Signals(self.signum).name
        super().__init__(self.signal_name)

    @property
    def exit_code(self) -> int:
        """128 + the signal's number: 130 for SIGINT, 143 for SIGTERM."""
        return 128 + self.signum


class RunTimeout(BaseException):  # noqa: N818 (like KeyboardInterrupt: not an error of the input)
    """A benchmark run passed its wall-clock limit (raised asynchronously in the running thread).

    A ``BaseException``, like ``KeyboardInterrupt``, so no ``except Exception`` on the way swallows
    it; the loop's ``finally`` blocks still stop the magnet and close the sinks.
    """
