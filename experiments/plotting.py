"""The experiments' figures, on matplotlib: one look for all of them.

Round ticks from matplotlib's locators, a light grid, units in every axis label, legends
outside the data (right of the axes), titles above the axes, and spreads over seeds as
error bars (mean +- one standard deviation) or bands. Paths are drawn with equal axes and
the lumen's walls.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only: no display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#7f7f7f"]


def figure(ncols: int = 1, nrows: int = 1, size: tuple[float, float] | None = None, **kw: Any) -> tuple[Any, Any]:
    """A figure and its axes (an array when there are several)."""
    if size is None:
        size = (6.4 * ncols + 1.6, 4.2 * nrows)
    fig, axes = plt.subplots(nrows, ncols, figsize=size, squeeze=False, **kw)
    return fig, axes.ravel() if axes.size > 1 else axes[0, 0]


def style(ax: Any, xlabel: str, ylabel: str, title: str | None = None, legend: bool = True) -> None:
    """Units-bearing labels, a grid, the legend outside the data."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=11)
    ax.grid(True, which="major", alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if legend and handles:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, frameon=False, fontsize=9)


def log_axes(ax: Any, x: bool = False, y: bool = False) -> None:
    """Log scale with plain numbers at 1, 2 and 5 x 10^k (not '4 x 10^1')."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    fmt = FuncFormatter(lambda v, _pos: f"{v:g}")
    for on, axis, setter in ((x, ax.xaxis, ax.set_xscale), (y, ax.yaxis, ax.set_yscale)):
        if not on:
            continue
        setter("log")
        axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(fmt)
        axis.set_minor_formatter(NullFormatter())


def save(fig: Any, path: str | Path, title: str | None = None) -> Path:
    """Write the PNG (parents made) and close the figure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if title:
        fig.suptitle(title, fontsize=12)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def mean_sd(per_seed: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, standard deviation and count over seeds, per x (NaNs, e.g. misses, are left out)."""
    m, s, n = [], [], []
    for vals in per_seed:
        v = np.asarray(vals, float)
        v = v[np.isfinite(v)]
        m.append(float(np.mean(v)) if len(v) else np.nan)
        s.append(float(np.std(v, ddof=1)) if len(v) > 1 else 0.0)
        n.append(len(v))
    return np.array(m), np.array(s), np.array(n)


def errorbars(
    ax: Any, x: Sequence[float], per_seed: Sequence[Sequence[float]], label: str, color: str, **kw: Any
) -> None:
    """Mean +- one standard deviation over seeds at each x."""
    m, s, _ = mean_sd(per_seed)
    ax.errorbar(x, m, yerr=s, marker="o", ms=4, capsize=3, color=color, label=label, **kw)


def band(ax: Any, t: np.ndarray, runs: np.ndarray, label: str, color: str) -> None:
    """Mean line and +- one standard deviation band of ``runs`` (n_seeds, len(t))."""
    runs = np.asarray(runs, float)
    m = np.nanmean(runs, axis=0)
    s = np.nanstd(runs, axis=0, ddof=1) if len(runs) > 1 else np.zeros_like(m)
    ax.plot(t, m, color=color, lw=1.4, label=f"{label} (mean of {len(runs)} seeds)")
    ax.fill_between(t, m - s, m + s, color=color, alpha=0.2, lw=0, label=f"{label} +- 1 sd")


def lumen_walls(ax: Any, mesh: Any, z_mm: float | None = None, color: str = "#a0784a") -> None:
    """The lumen's walls where the plane z = ``z_mm`` (default: mid-depth) cuts the mesh."""
    lo, hi = mesh.bounds
    z = 0.5 * (lo[2] + hi[2]) if z_mm is None else float(z_mm)
    sec = mesh.section(plane_origin=[0.0, 0.0, z], plane_normal=[0.0, 0.0, 1.0])
    if sec is None:
        return
    first = True
    for seg in sec.discrete:
        ax.plot(seg[:, 0], seg[:, 1], color=color, lw=1.3, label="lumen wall" if first else None)
        first = False


def histogram(path: str | Path, values: np.ndarray, bins: int, xlabel: str, title: str) -> Path:
    """A histogram of ``values`` (counts per bin), with its median and 99th percentile marked."""
    v = np.asarray(values, float)
    fig, ax = figure()
    ax.hist(v, bins=bins, color=COLORS[0], alpha=0.85, label=f"{len(v)} frames")
    for q, ls in ((50, "--"), (99, ":")):
        x = float(np.percentile(v, q))
        ax.axvline(x, color="k", ls=ls, lw=1, label=f"p{q} {x:.2f} ms")
    style(ax, xlabel, "frames")
    return save(fig, path, title)
