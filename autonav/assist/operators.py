"""Operators: simulated people for tests and sweeps, and inputs for real devices.

Every operator is an :class:`~autonav.episode.loop.OperatorSource` (``poll(t_s)`` -> the latest
:class:`~autonav.messages.OperatorInput`, or None). A simulated operator also watches the
twin (it is a run sink: it sees each frame's estimate, as a person sees the twin) and answers
with the lag of the display and of its reactions.

Simulated operators (:class:`SimOperatorSettings`, ``kind``):

- ``goal``: heads for its goal along the centerline, with noise proportional to its command,
  a reaction and fluoroscopy lag, and, at a rate, lapses of attention (the last command held);
- ``wrong-branch``: first heads for another goal, notices at the junction and corrects;
- ``pusher``: heads for its goal but keeps pushing sideways into the walls, and into any
  closed branch it passes;
- ``hands-off``: holds the deadman and lets go of the stick (for ``auto``: the policy drives).

:class:`ApiOperator` takes commands from Python (any device: a 3-D mouse, a haptic arm);
:class:`ZmqOperator` takes JSON lines over ZeroMQ on loopback.
"""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from autonav.assist.field import AssistMap
from autonav.errors import SettingsError
from autonav.messages import OperatorInput

FloatArray = NDArray[np.float64]
KINDS = ("goal", "wrong-branch", "pusher", "hands-off")


@dataclass(frozen=True)
class SimOperatorSettings:
    """A simulated operator (validated on construction).

    Attributes
    ----------
    goal : str
        The candidate it heads for (its intention; the assist is not told).
    kind : str
        "goal" | "wrong-branch" | "pusher" | "hands-off".
    speed_mm_s : float
        The speed it asks for, mm/s.
    noise : float
        Noise proportional to the command: each component gets N(0, noise x speed).
    lag_s : float
        How old the twin's estimate is when it reacts (display and reaction), s.
    lapse_per_s : float
        Rate of lapses of attention (the last command held), 1/s.
    lapse_s : float
        Mean length of a lapse, s.
    push : float
        The pusher's sideways push, as a share of its speed.
    wrong_goal : str or None
        The goal a ``wrong-branch`` operator heads for first (default: the nearest other one).
    correct_after_mm : float
        How far past the junction into the wrong branch it notices, mm.
    lookahead_mm : float
        How far ahead along the centerline it aims, mm.
    """

    goal: str
    kind: str = "goal"
    speed_mm_s: float = 6.0
    noise: float = 0.6
    lag_s: float = 0.2
    lapse_per_s: float = 0.05
    lapse_s: float = 0.8
    push: float = 0.8
    wrong_goal: str | None = None
    correct_after_mm: float = 4.0
    lookahead_mm: float = 6.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise SettingsError(f"unknown operator kind {self.kind!r} ({', '.join(KINDS)})")
        for name, lo, hi in (
            ("speed_mm_s", 0.0, 100.0),
            ("noise", 0.0, 10.0),
            ("lag_s", 0.0, 10.0),
            ("lapse_per_s", 0.0, 10.0),
            ("lapse_s", 0.0, 60.0),
            ("push", 0.0, 10.0),
            ("correct_after_mm", 0.0, 1000.0),
            ("lookahead_mm", 0.1, 1000.0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
                raise SettingsError(f"operator {name} must be in [{lo:g}, {hi:g}], got {v!r}")


class SimOperator:
    """A simulated person at the controls: watches the twin (a run sink), answers ``poll``.

    Parameters
    ----------
    settings : SimOperatorSettings
    amap : AssistMap
        The operator's own map (it knows the anatomy: every goal, closed or not).
    seed : int
        Its only randomness (noise, lapses) comes from this seed.
    """

    def __init__(self, settings: SimOperatorSettings, amap: AssistMap, seed: int) -> None:
        self.s = settings
        self.map = amap
        names = [c.name for c in amap.candidates]
        if settings.goal not in names:
            raise SettingsError(
                f"operator goal {settings.goal!r} is not a goal or branch end (have: {', '.join(names)})"
            )
        self.goal_k = names.index(settings.goal)
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x0A551]))
        self._seen: deque[tuple[float, FloatArray | None]] = deque(maxlen=4096)
        self._last = np.zeros(3)
        self._lapse_until = -math.inf
        self._t_last: float | None = None
        self.effort_mm = 0.0  # integral of |command| dt
        self.wrong_k: int | None = None
        if settings.kind == "wrong-branch":
            if settings.wrong_goal is not None:
                if settings.wrong_goal not in names:
                    raise SettingsError(f"wrong_goal {settings.wrong_goal!r} is not a goal or branch end")
                self.wrong_k = names.index(settings.wrong_goal)
            else:
                self.wrong_k = self._nearest_other_goal()
        self.corrected_at_s: float | None = None
        self._looked = False

    def _nearest_other_goal(self, p_mm: FloatArray | None = None, away_mm: float = 0.0) -> int | None:
        """The other candidate whose way parts from the goal's last: the likeliest wrong turn.

        With ``p_mm``: only candidates more than ``away_mm`` along the centerline from it (not
        where the robot already is); None when there is none.
        """
        g = self.map.candidates[self.goal_k].position_mm
        i = None if p_mm is None else self.map.nearest(p_mm)
        best, k_best = math.inf, None
        for k, c in enumerate(self.map.candidates):
            if k == self.goal_k or (i is not None and float(self.map.cost_mm[k, i]) <= away_mm):
                continue
            d = float(np.linalg.norm(np.asarray(c.position_mm) - g))
            if d < best:
                best, k_best = d, k
        return k_best

    # -- the run sink: what it sees -------------------------------------------

    def start(self, world: object, route: object, calibration: object) -> None:
        return None

    def frame(self, rec: object) -> None:
        est = rec.step.estimate  # type: ignore[attr-defined]
        self._seen.append((float(rec.step.time_s), np.asarray(est.position_mm, float).copy() if est.valid else None))  # type: ignore[attr-defined]

    def close(self, summary: object) -> None:
        return None

    # -- the source: what it does ---------------------------------------------

    def _seen_at(self, t_s: float) -> FloatArray | None:
        p = None
        for t, q in self._seen:
            if t <= t_s - self.s.lag_s + 1e-9:
                p = q
            else:
                break
        return p

    def poll(self, t_s: float) -> OperatorInput:
        dt = 0.0 if self._t_last is None else max(0.0, t_s - self._t_last)
        self._t_last = t_s
        s = self.s
        if t_s >= self._lapse_until and s.lapse_per_s > 0 and self.rng.random() < s.lapse_per_s * dt:
            self._lapse_until = t_s + self.rng.exponential(s.lapse_s)
        if s.kind == "hands-off":
            return OperatorInput(t_s, np.zeros(3), True)
        if t_s < self._lapse_until:
            u = self._last  # not watching: the hand stays where it was
        else:
            p = self._seen_at(t_s)
            u = np.zeros(3) if p is None else self._command(p, t_s)
            self._last = u
        self.effort_mm += float(np.linalg.norm(u)) * dt
        return OperatorInput(t_s, u, True)

    def _first_look(self, p: FloatArray) -> None:
        """At its first look at the twin: a wrong goal where the robot already is (a tube's own
        start end) is no wrong turn; another one farther away is, and with none the operator
        heads for its goal (there is no branch to take by mistake)."""
        self._looked = True
        if self.wrong_k is None or self.s.wrong_goal is not None:
            return
        away = 2.0 * self.s.correct_after_mm
        if float(self.map.cost_mm[self.wrong_k, self.map.nearest(p)]) > away:
            return
        self.wrong_k = self._nearest_other_goal(p, away)

    def _command(self, p: FloatArray, t_s: float) -> FloatArray:
        s, m = self.s, self.map
        k = self.goal_k
        if not self._looked:
            self._first_look(p)
        if self.wrong_k is not None and self.corrected_at_s is None:
            # It heads the wrong way until it sees itself getting farther from where it wants
            # to be: past the parting junction, into the wrong branch.
            cost = float(m.cost_mm[self.goal_k, m.nearest(p)])
            self._best_cost = min(getattr(self, "_best_cost", math.inf), cost)
            if cost > self._best_cost + s.correct_after_mm:
                self.corrected_at_s = t_s
            else:
                k = self.wrong_k
        d = m.direction(k, p, s.lookahead_mm)
        u = s.speed_mm_s * d
        if s.kind == "pusher":
            i = m.nearest(p)
            lat = m.lateral[i]
            side = 1.0 if (p - m.points_mm[i]) @ lat >= 0 else -1.0  # toward the nearer wall
            u = u + s.push * s.speed_mm_s * side * lat
            for g in m.gates:  # and into any closed branch within reach
                to_gate = g.point_mm - p
                dist = float(np.linalg.norm(to_gate))
                if dist < 3.0 * s.lookahead_mm:
                    u = u + s.push * s.speed_mm_s * to_gate / max(dist, 1e-9)
        u = u + self.rng.normal(0.0, s.noise * s.speed_mm_s, 3) * np.array([1.0, 1.0, 0.0])
        return u


class ApiOperator:
    """Commands from Python (a device driver, a script): ``send(velocity_mm_s, deadman)``; thread-safe.

    A command older than ``timeout_s`` counts as released (a device that stops sending stops the robot).
    """

    def __init__(self, timeout_s: float = 0.5) -> None:
        if not (0.0 < timeout_s <= 60.0):
            raise SettingsError(f"timeout_s must be in (0, 60] s, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self._lock = threading.Lock()
        self._cmd: tuple[float, FloatArray, bool] | None = None
        self._t_now = 0.0
        self.effort_mm = 0.0
        self._t_last: float | None = None

    def send(self, velocity_mm_s: object, deadman: bool = True, t_s: float | None = None) -> None:
        """The operator's command now (or at simulated time ``t_s``): velocity (3,) mm/s, twin frame."""
        v = np.asarray(velocity_mm_s, float).reshape(-1)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise SettingsError(f"an operator velocity is 3 finite numbers (mm/s), got {velocity_mm_s!r}")
        with self._lock:
            self._cmd = (self._t_now if t_s is None else float(t_s), v, bool(deadman))

    def poll(self, t_s: float) -> OperatorInput | None:
        with self._lock:
            self._t_now = t_s
            cmd = self._cmd
        dt = 0.0 if self._t_last is None else max(0.0, t_s - self._t_last)
        self._t_last = t_s
        if cmd is None:
            return None
        t, v, dead = cmd
        if t_s - t > self.timeout_s:
            return OperatorInput(t_s, np.zeros(3), False)
        if dead:
            self.effort_mm += float(np.linalg.norm(v)) * dt
        return OperatorInput(t_s, v, dead)


def parse_command(line: str | bytes) -> tuple[FloatArray, bool]:
    """One JSON line of the ZeroMQ input: ``{"velocity_mm_s": [x, y, z], "deadman": true}``.

    Raises SettingsError naming what is wrong (the line is refused, the robot keeps its last command).
    """
    try:
        msg = json.loads(line)
    except (ValueError, UnicodeDecodeError) as exc:
        raise SettingsError(f"operator input is not JSON: {exc}") from None
    if not isinstance(msg, dict) or "velocity_mm_s" not in msg:
        raise SettingsError('operator input must be an object with "velocity_mm_s" (and "deadman")')
    v = msg["velocity_mm_s"]
    if not (
        isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
    ):
        raise SettingsError(f'"velocity_mm_s" must be 3 numbers (mm/s), got {v!r}')
    vel = np.asarray(v, float)
    if not np.all(np.isfinite(vel)):
        raise SettingsError('"velocity_mm_s" must be finite')
    dead = msg.get("deadman", True)
    if not isinstance(dead, bool):
        raise SettingsError(f'"deadman" must be true or false, got {dead!r}')
    return vel, dead


class ZmqOperator(ApiOperator):
    """JSON lines over a ZeroMQ PULL socket bound on loopback (``tcp://127.0.0.1:PORT``).

    Each message is one command (:func:`parse_command`), or a request to the arbiter:
    ``{"mode": "auto"}``, ``{"goal": "END_B2"}``, ``{"speed_limit_mm_s": 4}`` (applied at the
    next frame, once an arbiter is attached). A bad message is counted in ``rejected`` with its
    reason kept in ``last_error``, and never stops the run.
    """

    REQUESTS = ("mode", "goal", "speed_limit_mm_s")

    def __init__(self, host: str = "127.0.0.1", port: int = 0, timeout_s: float = 0.5) -> None:
        import zmq

        super().__init__(timeout_s)
        ctx: Any = zmq.Context.instance()
        self._sock = ctx.socket(zmq.PULL)
        self._sock.setsockopt(zmq.LINGER, 0)
        if port:
            self._sock.bind(f"tcp://{host}:{int(port)}")
            self.port = int(port)
        else:
            self.port = int(self._sock.bind_to_random_port(f"tcp://{host}"))
        self.url = f"tcp://{host}:{self.port}"
        self.rejected = 0
        self.last_error: str | None = None
        self.arbiter: Any = None

    def attach(self, arbiter: Any) -> None:
        """The arbiter that mode, goal and speed requests go to."""
        self.arbiter = arbiter

    def _request(self, raw: bytes) -> bool:
        """Handle ``raw`` if it is an arbiter request (True), else leave it to :func:`parse_command`."""
        try:
            msg = json.loads(raw)
        except (ValueError, UnicodeDecodeError):
            return False
        if not isinstance(msg, dict) or "velocity_mm_s" in msg or not set(msg) & set(self.REQUESTS):
            return False
        unknown = sorted(set(msg) - set(self.REQUESTS))
        if unknown:
            raise SettingsError(f"operator request: unknown key(s) {', '.join(unknown)} ({', '.join(self.REQUESTS)})")
        if self.arbiter is None:
            raise SettingsError("operator request before the run started")
        speed = msg.get("speed_limit_mm_s")
        if speed is not None and (isinstance(speed, bool) or not isinstance(speed, (int, float))):
            raise SettingsError(f'"speed_limit_mm_s" must be a number (mm/s), got {speed!r}')
        self.arbiter.request(
            mode=None if msg.get("mode") is None else str(msg["mode"]),
            goal=None if msg.get("goal") is None else str(msg["goal"]),
            speed_limit_mm_s=None if speed is None else float(speed),
        )
        return True

    def poll(self, t_s: float) -> OperatorInput | None:
        import zmq

        while True:
            try:
                raw = self._sock.recv(flags=zmq.NOBLOCK)
            except zmq.Again:
                break
            try:
                if self._request(raw):
                    continue
                v, dead = parse_command(raw)
            except SettingsError as exc:
                self.rejected += 1
                self.last_error = str(exc)
                continue
            self.send(v, dead, t_s)
        return super().poll(t_s)

    def close(self) -> None:
        self._sock.close(linger=0)
