"""Kalman tracking of the robot in the twin's image plane (filterpy), with depth from a prior.

Constant-velocity model in x-y (mm), dt from the frame timestamps, Mahalanobis gating of
measurements, misses bridged by prediction, re-acquisition after consecutive misses, held
(duplicated) frames recognised and not counted as new evidence. Single-plane fluoroscopy
does not observe depth: z comes from a :class:`DepthModel` (the lumen's centerline under the
estimate, or a constant), with that model's uncertainty in the covariance, never zero. Out
come 3-D estimates with covariance and the seed's three velocities: instantaneous, 1 s and
10 s averages (mm/s).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from autonav.errors import SettingsError, TrackingError
from autonav.messages import Estimate

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TrackerSettings:
    """Settings of :class:`Tracker`.

    Attributes
    ----------
    measurement_sigma_mm : float
        Standard deviation of one position measurement, mm.
    accel_sigma_mm_s2 : float
        Process noise: white acceleration, mm/s^2.
    gate_chi2 : float
        Mahalanobis gate on the 2-D innovation (13.8 = 99.9 %).
    reacquire_after : int
        After this many consecutive gated-out or missing measurements the next one restarts the track.
    lost_after_s : float
        With no accepted measurement for this long the estimate is marked invalid.
    depth_mm, depth_sigma_mm : float
        z of the estimate and its standard deviation when no :class:`DepthModel` is given, mm
        (single-plane fluoroscopy does not observe depth).
    """

    measurement_sigma_mm: float = 0.2
    accel_sigma_mm_s2: float = 30.0
    gate_chi2: float = 13.8
    reacquire_after: int = 5
    lost_after_s: float = 1.0
    depth_mm: float = 0.0
    depth_sigma_mm: float = 10.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.depth_mm) and self.depth_sigma_mm > 0):
            raise SettingsError("depth_mm must be finite and depth_sigma_mm positive")
        if self.measurement_sigma_mm <= 0 or self.accel_sigma_mm_s2 <= 0 or self.gate_chi2 <= 0:
            raise SettingsError("tracker noise levels and gate must be positive")
        if self.reacquire_after < 1 or self.lost_after_s <= 0:
            raise SettingsError("reacquire_after must be >= 1 and lost_after_s > 0")


class DepthModel(Protocol):
    """Depth (z, mm) of the robot where the image sees it at (x, y), and its standard deviation, mm.

    ``sigma_xy_mm`` is the in-plane estimate's standard deviation, mm (a model may widen its
    own with it). A model with state (the chain the robot is in) has a ``reset()``, called when
    the tracker is.
    """

    def __call__(self, x_mm: float, y_mm: float, sigma_xy_mm: float = 0.0) -> tuple[float, float]: ...


@dataclass(frozen=True)
class ConstantDepth:
    """The same depth everywhere (a flat phantom whose depth is known to ``sigma_mm``)."""

    z_mm: float
    sigma_mm: float

    def __call__(self, x_mm: float, y_mm: float, sigma_xy_mm: float = 0.0) -> tuple[float, float]:
        return self.z_mm, self.sigma_mm


class Estimator(Protocol):
    """What the navigator needs from the estimator between detection and control."""

    @property
    def last_seen_s(self) -> float | None: ...

    def update(self, t_s: float, measurement_mm: FloatArray | None, frame_id: object = None) -> Estimate: ...

    def current(self, t_s: float) -> Estimate: ...

    def velocities(self) -> dict[str, float]: ...


class Tracker:
    """The estimator between detection and control (state is real: the filter).

    Parameters
    ----------
    settings : TrackerSettings, optional
    depth : DepthModel, optional
        Where z comes from; :class:`ConstantDepth` from the settings when omitted.
    """

    def __init__(self, settings: TrackerSettings | None = None, depth: DepthModel | None = None) -> None:
        self.s = settings or TrackerSettings()
        self.depth: DepthModel = depth or ConstantDepth(self.s.depth_mm, self.s.depth_sigma_mm)
        self._kf: KalmanFilter | None = None
        self._t: float | None = None
        self._t_seen: float | None = None
        self._misses = 0
        self._last_frame: object = None
        self._hist: deque[tuple[float, FloatArray]] = deque()
        self.rejected = 0

    def reset(self) -> None:
        reset_depth = getattr(self.depth, "reset", None)
        if callable(reset_depth):
            reset_depth()
        self.__init__(self.s, self.depth)  # type: ignore[misc]

    def _start(self, z: FloatArray, t: float) -> None:
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([z[0], z[1], 0.0, 0.0])
        kf.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
        kf.R = np.eye(2) * self.s.measurement_sigma_mm**2
        kf.P = np.diag([self.s.measurement_sigma_mm**2] * 2 + [25.0**2] * 2)
        self._kf = kf
        self._t_seen = t
        self._misses = 0

    def _predict(self, dt: float) -> None:
        kf = self._kf
        if kf is None:
            raise RuntimeError("tracker: predict before the first measurement")
        kf.F = np.array([[1.0, 0, dt, 0], [0, 1.0, 0, dt], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
        q = self.s.accel_sigma_mm_s2**2
        G = np.array([[0.5 * dt * dt, 0], [0, 0.5 * dt * dt], [dt, 0], [0, dt]])
        kf.Q = G @ G.T * q
        kf.predict()

    def update(self, t_s: float, measurement_mm: FloatArray | None, frame_id: object = None) -> Estimate:
        """Advance to ``t_s`` and fuse a measurement (x, y[, z] mm, twin frame) or a miss (None).

        Only x and y are used: a z in the measurement (NaN from single-plane images) is ignored
        and the estimate's z comes from the depth model.

        ``frame_id``: an identifier of the image content (e.g. a hash); a frame equal to the
        previous one is a held frame (the C-arm repeats the last pulse) and adds no evidence.
        """
        if not math.isfinite(t_s):
            raise TrackingError(f"frame time must be finite, got {t_s}")
        if self._t is not None and t_s < self._t:
            raise TrackingError(f"frame time went backwards ({t_s:.4f} s < {self._t:.4f} s)")
        z = None
        if measurement_mm is not None:
            z = np.asarray(measurement_mm, float)[:2]
            if not np.all(np.isfinite(z)):
                raise TrackingError("measurement must be finite")
        held = frame_id is not None and frame_id == self._last_frame
        self._last_frame = frame_id if frame_id is not None else self._last_frame
        if self._kf is None:
            if z is None or held:
                self._t = t_s
                return self._estimate(t_s)
            self._start(z, t_s)
            self._t = t_s
            return self._record(t_s)
        dt = t_s - (self._t if self._t is not None else t_s)
        if dt > 0:
            self._predict(dt)
        self._t = t_s
        if z is not None and not held:
            kf = self._kf
            y = z - kf.H @ kf.x
            S = kf.H @ kf.P @ kf.H.T + kf.R
            d2 = float(y @ np.linalg.solve(S, y))
            if d2 <= self.s.gate_chi2:
                kf.update(z)
                self._t_seen = t_s
                self._misses = 0
            else:
                self.rejected += 1
                self._misses += 1
                if self._misses >= self.s.reacquire_after:
                    self._start(z, t_s)  # re-acquire: the old track was wrong or lost
        elif z is None:
            self._misses += 1
        return self._record(t_s)

    def _record(self, t: float) -> Estimate:
        est = self._estimate(t)
        if est.valid:
            self._hist.append((t, est.position_mm[:2].copy()))
            while self._hist and t - self._hist[0][0] > 10.0 + 1e-9:
                self._hist.popleft()
        return est

    @property
    def last_seen_s(self) -> float | None:
        """Time of the last accepted measurement, s (None before the first)."""
        return self._t_seen

    def current(self, t_s: float) -> Estimate:
        """The latest estimate (not advanced to ``t_s``), e.g. for a search window; validity judged at ``t_s``."""
        return self._estimate(t_s)

    def _estimate(self, t: float) -> Estimate:
        if self._kf is None:
            return Estimate(t, np.full(3, np.nan), np.zeros(3), np.full((3, 3), np.inf), False, "tracker")
        x = self._kf.x
        P = self._kf.P
        sxy = math.sqrt(max(float(np.max(np.linalg.eigvalsh(P[:2, :2]))), 0.0))
        z, sz = self.depth(float(x[0]), float(x[1]), sxy)
        cov = np.zeros((3, 3))
        cov[:2, :2] = P[:2, :2]
        cov[2, 2] = sz * sz  # the depth prior's uncertainty, independent of the image-plane filter
        valid = self._t_seen is not None and (t - self._t_seen) <= self.s.lost_after_s
        return Estimate(t, np.array([x[0], x[1], z]), np.array([x[2], x[3], 0.0]), cov, bool(valid), "tracker")

    def velocities(self) -> dict[str, float]:
        """The seed's three speeds, mm/s: instantaneous (filter), and 1 s and 10 s averages."""
        out = {"instant_mm_s": 0.0, "avg_1s_mm_s": 0.0, "avg_10s_mm_s": 0.0}
        if self._kf is not None:
            out["instant_mm_s"] = float(np.hypot(self._kf.x[2], self._kf.x[3]))
        if len(self._hist) >= 2:
            t_now, p_now = self._hist[-1]
            for key, win in (("avg_1s_mm_s", 1.0), ("avg_10s_mm_s", 10.0)):
                old = [(t, p) for t, p in self._hist if t_now - t <= win + 1e-9]
                t0, p0 = old[0]
                if t_now > t0:
                    out[key] = float(np.linalg.norm(p_now - p0) / (t_now - t0))
        return out
