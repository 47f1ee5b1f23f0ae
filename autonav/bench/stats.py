"""Aggregate figures with honest intervals (after rliable): bootstrap CIs, IQM, profiles, P(improvement).

Pure functions on arrays; the random generator is made from a fixed seed, so a report is
reproducible to the digit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

Stat = Callable[[NDArray[np.float64]], float]


def iqm(x: ArrayLike) -> float:
    """Interquartile mean: the mean of the middle 50 % (robust to a few outliers, unlike the mean)."""
    a = np.sort(np.asarray(x, float))
    if a.size == 0:
        return float("nan")
    lo, hi = int(np.floor(0.25 * a.size)), int(np.ceil(0.75 * a.size))
    return float(np.mean(a[lo:hi])) if hi > lo else float(np.mean(a))


def bootstrap_ci(
    x: ArrayLike,
    stat: Stat = np.mean,
    strata: Sequence[str] | None = None,
    n_boot: int = 2000,
    level: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """The statistic and its percentile bootstrap interval.

    Parameters
    ----------
    x : (n,) float
    strata : (n,) str, optional
        Resample within each stratum (rliable's stratified bootstrap), so every family keeps
        its share of the sample.
    """
    a = np.asarray(x, float)
    if a.size == 0:
        return float("nan"), float("nan"), float("nan")
    point = float(stat(a))
    rng = np.random.default_rng(seed)
    if strata is None:
        idx = rng.integers(0, a.size, size=(n_boot, a.size))
    else:
        s = np.asarray(strata)
        groups = [np.flatnonzero(s == k) for k in dict.fromkeys(s.tolist())]
        idx = np.hstack([g[rng.integers(0, g.size, size=(n_boot, g.size))] for g in groups])
    boots = np.array([stat(a[i]) for i in idx])
    lo, hi = np.quantile(boots, [(1 - level) / 2, 1 - (1 - level) / 2])
    return point, float(lo), float(hi)


def performance_profile(scores: ArrayLike, taus: ArrayLike) -> NDArray[np.float64]:
    """Share of runs whose score exceeds each threshold tau (rliable's performance profile)."""
    s = np.asarray(scores, float)
    t = np.asarray(taus, float)
    if s.size == 0:
        return np.full(t.shape, np.nan)
    return np.mean(s[None, :] > t[:, None], axis=1)


def probability_of_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """P(X > Y) for one draw of each (ties count a half): the Mann-Whitney U over n m."""
    a, b = np.asarray(x, float), np.asarray(y, float)
    if a.size == 0 or b.size == 0:
        return float("nan")
    gt = (a[:, None] > b[None, :]).sum()
    eq = (a[:, None] == b[None, :]).sum()
    return float((gt + 0.5 * eq) / (a.size * b.size))


def paired_difference_ci(a: ArrayLike, b: ArrayLike, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Mean of b - a over paired problems, with its bootstrap interval."""
    d = np.asarray(b, float) - np.asarray(a, float)
    return bootstrap_ci(d, np.mean, n_boot=n_boot, seed=seed)
