"""Draw a top view of every built-in world: lumen, true centerline, start, goals, fiducials, in mm.

Run: ``python experiments/render_worlds.py`` -> ``experiments/out/worlds/<id>.png``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from matplotlib.collections import PolyCollection

from autonav.world import World, list_world_ids, resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import COLORS, figure, save, style  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "worlds"


def draw_top(world: World, path: Path) -> Path:
    """The world seen from above (looking down -z), axes in mm of the twin frame, equal scale."""
    mesh = world.lumen.mesh
    lo, hi = mesh.bounds
    ext = hi - lo
    fig, ax = figure(size=(min(14.0, 3.0 + 8.0 * ext[0] / max(ext[1], 1e-9)), 7.0))
    # Every face projected and filled: the union is the lumen's footprint at any depth (a 3-D
    # vessel's mid-depth section would miss the parts above and below it).
    tri = mesh.triangles[:, :, :2]
    ax.add_collection(
        PolyCollection(tri, facecolors="#9cc3e6", edgecolors="#9cc3e6", linewidths=0.3, label="lumen (projected)")
    )
    for i, p in enumerate(world.truth_centerline):
        ax.plot([p.start_mm[0], p.end_mm[0]], [p.start_mm[1], p.end_mm[1]], color="0.25", lw=0.9,
                label="true centerline" if i == 0 else None)  # fmt: skip
    for i, f in enumerate(world.fiducials):
        ax.plot(*f.position_mm[:2], "o", ms=6, color=COLORS[4], label="fiducial" if i == 0 else None)
        ax.annotate(f.name, f.position_mm[:2], xytext=(5, 5), textcoords="offset points", color=COLORS[4], fontsize=9)
    ax.plot(*world.start.position_mm[:2], "o", ms=7, color=COLORS[2], label="start")
    ax.annotate(world.start.name, world.start.position_mm[:2], xytext=(6, -12), textcoords="offset points",
                color=COLORS[2], fontsize=9)  # fmt: skip
    for i, g in enumerate(world.goals):
        ax.plot(*g.position_mm[:2], "s", ms=6, color=COLORS[1], label="goal" if i == 0 else None)
        ax.annotate(g.name, g.position_mm[:2], xytext=(6, -12), textcoords="offset points", color=COLORS[1], fontsize=9)
    pts = np.vstack([lo[:2], hi[:2]] + [np.asarray(f.position_mm[:2]) for f in world.fiducials])
    pad = 0.06 * float(np.max(np.ptp(pts, axis=0)))
    ax.set_xlim(pts[:, 0].min() - pad, pts[:, 0].max() + pad)
    ax.set_ylim(pts[:, 1].min() - pad, pts[:, 1].max() + pad)
    ax.set_aspect("equal")
    style(ax, "x, mm (twin frame)", "y, mm (twin frame)")
    return save(fig, path, f"{world.id}: {world.robot.kind}, radius {world.robot.radius_mm:g} mm (top view)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    for wid in list_world_ids():
        path = draw_top(resolve_world(wid), a.out / f"{wid}.png")
        print(f"wrote {path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path}")


if __name__ == "__main__":
    main()
