"""Render a top-view PNG of every built-in world (lumen, true centerline, start, goals, fiducials).

Run: ``python experiments/render_worlds.py`` -> ``experiments/out/worlds/<id>.png``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from autonav.world import World, list_world_ids, resolve_world

OUT = Path(__file__).resolve().parent / "out" / "worlds"


def render_top(world: World, px_per_mm: float = 6.0, margin_mm: float = 12.0) -> np.ndarray:
    """Top view (looking down -z), BGR uint8 image."""
    mesh = world.lumen.mesh
    pts = [mesh.bounds[0][:2], mesh.bounds[1][:2]] + [np.array(f.position_mm[:2]) for f in world.fiducials]
    lo = np.min(pts, axis=0) - margin_mm
    hi = np.max(pts, axis=0) + margin_mm
    scale = min(px_per_mm, 1600.0 / float(np.max(hi - lo)))
    w, h = (np.ceil((hi - lo) * scale)).astype(int)

    def to_px(p: np.ndarray) -> np.ndarray:
        q = (np.atleast_2d(p)[:, :2] - lo) * scale
        return np.column_stack([q[:, 0], h - q[:, 1]])

    img = np.full((h, w, 3), 255, np.uint8)
    tri = to_px(mesh.triangles.reshape(-1, 3)).reshape(-1, 3, 2)
    for t in tri:  # one call per triangle: fillPoly's even-odd rule would cancel overlapping faces
        cv2.fillConvexPoly(img, np.round(t * 16).astype(np.int32), (235, 190, 150), lineType=cv2.LINE_AA, shift=4)
    for p in world.truth_centerline:
        a, b = to_px(np.array([p.start_mm, p.end_mm]))
        cv2.line(img, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), (60, 60, 60), 1, cv2.LINE_AA)
    for f in world.fiducials:
        c = to_px(np.array(f.position_mm))[0]
        cv2.circle(img, tuple(np.round(c).astype(int)), max(3, int(f.diameter_mm * scale / 2)), (0, 140, 255), -1)
        cv2.putText(
            img, f.name, tuple(np.round(c + [6, -6]).astype(int)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 100, 200), 1
        )
    for name, pos, col in [(world.start.name, world.start.position_mm, (0, 160, 0))] + [
        (g.name, g.position_mm, (0, 0, 220)) for g in world.goals
    ]:
        c = to_px(np.array(pos))[0]
        cv2.circle(img, tuple(np.round(c).astype(int)), 5, col, -1)
        cv2.putText(img, name, tuple(np.round(c + [7, 14]).astype(int)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1)
    cv2.putText(img, f"{world.id}  ({1 / scale:.3f} mm/px)", (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1)
    return img


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    for wid in list_world_ids():
        img = render_top(resolve_world(wid))
        path = a.out / f"{wid}.png"
        cv2.imwrite(str(path), img)
        print(f"wrote {path} ({img.shape[1]}x{img.shape[0]})")


if __name__ == "__main__":
    main()
