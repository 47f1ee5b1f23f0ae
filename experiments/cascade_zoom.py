"""The cascade with the robot's size given, side by side: candidates shown to the net at their own
fitted size, as before, or zoomed so that the *given* radius is the net's training bead
(``CascadeSettings.zoom_to_hint``), and with a second calibration file where one is named.

Each frame is read as ``autonav detect IMAGE --radius-px R`` reads a user's file, with R the
robot's true radius (px); a robot-free frame gets the size of a robot that is not in view
(drawn 3-14 px from its seed, as ``cascade_features.py --hint truth``). Two sets of frames, the
same as ``cascade_early_exit.py``:
- the second renderer's six chains (``foreign_xray.py``, evaluation seeds 0..n-1 per chain
  plus n/2 robot-free frames per chain at seeds 100,000+);
- the simulator's own camera (``cascade_own.py``'s frames, seeds 9000+; 2n of them);
each seed offset by ``--seed0`` (500,000: the split the zoom's rule was tried on before it was
judged on the seeds above).

Printed per set and setting: robots with CNR >= 3 missed (beads / helices), wrong places,
robot-free frames answered, the median and p95 centre error of the hits (px) and the p50 time.

    taskset -c 0 python experiments/cascade_zoom.py --n 60 --model heatmap_v1
    taskset -c 0 python experiments/cascade_zoom.py --n 60 --model heatmap_v2 \\
        --calibration NEW.cascade.json      # adds the zoomed cascade judged by that map
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_xray  # noqa: E402
from bench_detector_domains import read_as_user  # noqa: E402
from cascade_early_exit import counts, robot_visible_free, timed_answer  # noqa: E402
from cascade_own import own_frame  # noqa: E402

OUT = Path("experiments/out/detector/zoom")


def frames(n: int, seed0: int = 0):
    """(set, image, truth px or None, kind or None, the size a user gives px, CNR of the robot or None)."""
    from autonav.perception.cascade import measure_cnr

    for dom in foreign_xray.DOMAINS:
        for seed, forced in [(seed0 + s, None) for s in range(n)] + [
            (seed0 + 100_000 + s, False) for s in range(n // 2)
        ]:
            data, suffix, t = foreign_xray.render(dom, seed, robot=forced)
            hint = t.radius_px if t.kind else float(np.random.default_rng(seed).uniform(3.0, 14.0))
            yield "second renderer", read_as_user(data, suffix), t.center_px, t.kind, hint, t.cnr
    for seed in range(seed0 + 9000, seed0 + 9000 + 2 * n):
        img, truth, kind, r = own_frame(seed)
        cnr = None if truth is None else measure_cnr(img, float(truth[0]), float(truth[1]), r)
        yield "own camera", img, truth, None if truth is None else kind, r, cnr


def summarize(rows: list[dict], names: list[str]) -> list[dict]:
    summary = []
    for set_ in ("second renderer", "own camera"):
        for name in names:
            rs = [x for x in rows if x["set"] == set_ and x["setting"] == name]
            _, vis, _ = robot_visible_free(rs)
            errs = np.array([x["error_px"] for x in vis if x["hit"]] or [np.nan])
            e = {
                "set": set_,
                "setting": name,
                **counts(rs),
                "err_median_px": float(np.nanmedian(errs)),
                "err_p95_px": float(np.nanpercentile(errs, 95)),
                "p50_ms": float(np.median([x["ms"] for x in rs])),
            }
            summary.append(e)
            print(
                f"{set_:16s} {name:34s} missed {e['missed']:3d} of {e['visible']:3d} "
                f"({e['missed_bead']} / {e['missed_helix']}), wrong {e['wrong_place']:3d}, "
                f"false {e['false']:3d} of {e['robot_free']:3d}; error px median {e['err_median_px']:.2f} "
                f"p95 {e['err_p95_px']:.2f}; p50 {e['p50_ms']:.1f} ms"
            )
    return summary


def main() -> None:
    from autonav.perception.cascade import Calibration, CascadeDetector, CascadeSettings, calibration_beside
    from autonav.perception.learned import resolve_model

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=60, help="frames with a drawn robot per chain (2n of the own camera)")
    ap.add_argument("--model", default="heatmap_v1", help="the net (its calibration beside it, if any)")
    ap.add_argument("--calibration", type=Path, default=None, help="another map, judged zoomed")
    ap.add_argument(
        "--seed0", type=int, default=0, help="added to every seed (500000: the split the rule was tried on)"
    )
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    model = resolve_model(a.model)
    beside = calibration_beside(model)
    settings: dict[str, dict] = {"own size": {"zoom_to_hint": False}, "zoomed to the given size": {}}
    if beside is not None and not beside.zoom_to_hint:  # zoomed against the map's wish, to see what it does
        settings["zoomed to the given size"] = {"calibration": dataclasses.replace(beside, zoom_to_hint=True)}
    if a.calibration is not None:
        settings[f"zoomed, {a.calibration.name}"] = {
            "calibration": dataclasses.replace(Calibration.load(a.calibration), zoom_to_hint=True)
        }
    base = CascadeSettings(model_path=model, radius_known=True)
    rows = []
    for set_, img, truth, kind, hint, cnr in frames(a.n, a.seed0):
        for name, over in settings.items():
            det = CascadeDetector(dataclasses.replace(base, radius_px=hint, **over))
            row = timed_answer(det, img, truth, kind, hint, cnr)
            rows.append({"set": set_, "setting": name, "hint_px": hint, **row})
    summary = summarize(rows, list(settings))
    out = a.out or OUT / f"{a.model}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps({"model": a.model, "n": a.n, "seed0": a.seed0, "summary": summary, "rows": rows}, indent=1)
    )


if __name__ == "__main__":
    main()
