"""The cascade's early exit, side by side: the same frames through the cascade with the net's
whole-frame pass always run (``early_exit_score=None``) and skipped once a contrast candidate is
accepted with a score of at least 0.9 or 0.8 (``CascadeSettings.early_exit_score``), and at 0.9
with the pass at half the resolution (``proposal_scale=0.5``) where it runs.

Two sets of frames, each read as ``autonav detect`` reads a user's file:
- the second renderer's six chains (``experiments/foreign_xray.py``, evaluation seeds 0..n-1 per
  chain plus n/2 robot-free frames per chain at seeds 100,000+, as ``cascade_features.py``);
- the simulator's own camera (``experiments/cascade_own.py``'s tuning split, seeds 9000+).

Every detector sees every frame in turn in one process, so the times compare (pin it to one
core with ``taskset -c 0``). Printed per set and setting: robots with CNR >= 3 missed (beads /
helices), wrong places, robot-free frames answered, and the p50 time of frames with a robot and
of robot-free frames.

    taskset -c 0 python experiments/cascade_early_exit.py --n 60                     # heatmap_v1, ~10 min
    taskset -c 0 python experiments/cascade_early_exit.py --n 60 --model heatmap_v2  # its nine-term map
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_xray  # noqa: E402
from bench_detector_domains import read_as_user  # noqa: E402
from cascade_own import own_frame  # noqa: E402

OUT = Path("experiments/out/detector/early_exit")
SETTINGS: dict[str, dict] = {
    "always": {"early_exit_score": None},
    "exit at 0.9": {"early_exit_score": 0.9},
    "exit at 0.8": {"early_exit_score": 0.8},
    "exit at 0.9, pass at half scale": {"early_exit_score": 0.9, "proposal_scale": 0.5},
}


def frames(n: int):
    """(set, image, truth px or None, kind or None, radius px, CNR of the robot or None)."""
    from autonav.perception.cascade import measure_cnr

    for dom in foreign_xray.DOMAINS:
        for seed, forced in [(s, None) for s in range(n)] + [(100_000 + s, False) for s in range(n // 2)]:
            data, suffix, t = foreign_xray.render(dom, seed, robot=forced)
            yield "second renderer", read_as_user(data, suffix), t.center_px, t.kind, t.radius_px, t.cnr
    for seed in range(9000, 9000 + n):
        img, truth, kind, r = own_frame(seed)
        cnr = None if truth is None else measure_cnr(img, float(truth[0]), float(truth[1]), r)
        yield "own camera", img, truth, None if truth is None else kind, r, cnr


def timed_answer(det, img: np.ndarray, truth: np.ndarray | None, kind: str | None, r: float, cnr: float | None) -> dict:
    """One detector's answer on one frame, timed and judged (a hit: within max(3 px, r) of the truth)."""
    t0 = time.perf_counter()
    d = det(img)
    ms = 1e3 * (time.perf_counter() - t0)
    err = None if d.center_px is None or truth is None else float(np.hypot(*(np.asarray(d.center_px) - truth)))
    return {
        "kind": kind,
        "cnr": cnr,
        "found": d.center_px is not None,
        "hit": err is not None and err <= max(3.0, r),
        "error_px": err,
        "ms": ms,
    }


def robot_visible_free(rows: list[dict]) -> tuple[list[dict], list[dict], list[dict]]:
    """The rows with a robot, those with a visible one (CNR >= 3), and the robot-free ones."""
    rob = [x for x in rows if x["kind"]]
    vis = [x for x in rob if x["cnr"] is not None and x["cnr"] >= 3.0]
    return rob, vis, [x for x in rows if not x["kind"]]


def counts(rows: list[dict]) -> dict:
    """Visible robots missed (beads / helices), wrong places and robot-free frames answered."""
    rob, vis, free = robot_visible_free(rows)
    miss = [x for x in vis if not x["hit"]]
    return {
        "visible": len(vis),
        "missed": len(miss),
        "missed_bead": sum(x["kind"] == "bead" for x in miss),
        "missed_helix": sum(x["kind"] == "helix" for x in miss),
        "wrong_place": sum(x["found"] and not x["hit"] for x in rob),
        "robot_free": len(free),
        "false": sum(x["found"] for x in free),
    }


def main() -> None:
    from autonav.perception.cascade import CascadeDetector, CascadeSettings
    from autonav.perception.learned import resolve_model

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=60, help="frames with a drawn robot per chain (and of the own camera)")
    ap.add_argument("--model", default="heatmap_v1", help="the net (its calibration beside it, if any)")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    base = CascadeSettings(model_path=resolve_model(a.model))
    dets = {k: CascadeDetector(dataclasses.replace(base, **v)) for k, v in SETTINGS.items()}
    rows = []
    for set_, img, truth, kind, r, cnr in frames(a.n):
        for name, det in dets.items():
            rows.append({"set": set_, "setting": name, **timed_answer(det, img, truth, kind, r, cnr)})
    summary = []
    for set_ in ("second renderer", "own camera"):
        for name in SETTINGS:
            rs = [x for x in rows if x["set"] == set_ and x["setting"] == name]
            rob, vis, free = robot_visible_free(rs)
            e = {
                "set": set_,
                "setting": name,
                **counts(rs),
                "p50_ms_robot": float(np.median([x["ms"] for x in rob])),
                "p50_ms_robot_free": float(np.median([x["ms"] for x in free])),
                "p50_ms_visible": float(np.median([x["ms"] for x in vis])),
            }
            summary.append(e)
            print(
                f"{set_:16s} {name:32s} missed {e['missed']:3d} of {e['visible']:3d} "
                f"({e['missed_bead']} / {e['missed_helix']}), wrong {e['wrong_place']:3d}, "
                f"false {e['false']:3d} of {e['robot_free']:3d}; p50 ms: robot {e['p50_ms_robot']:6.1f}, "
                f"CNR >= 3 {e['p50_ms_visible']:6.1f}, robot-free {e['p50_ms_robot_free']:6.1f}"
            )
    out = a.out or OUT / f"{a.model}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"model": a.model, "n": a.n, "summary": summary, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
