"""The default cascade's fixed acceptance rule, chosen on tuning splits of both renderers.

With ``heatmap_v1`` (the default net, no calibration beside it) the cascade accepts a candidate
when the net sees it (presence >= ``presence_threshold``) or when it is plainly dark (CNR >=
``cnr_accept``) and the net does not rule it out (presence >= ``presence_floor``); the most
robot-like accepted candidate wins. That rule was chosen on the simulator's own camera alone,
and on the second renderer (``foreign_xray.py``) it answers most robot-free frames. Here the
three numbers are chosen again, on frames that no judgement uses:

- **tuning**: the second renderer's seeds 500,000+ (``--n`` per chain) and the own camera's
  seeds 9,000+ (``--n-own``; ``cascade_own.py``'s tuning split). Every rule on the grid is
  scored on both: the one with the fewest errors over the two, and the one with the fewest
  errors among those that miss no more visible robots than the shipped rule. An error is a
  visible robot (CNR >= 3) missed, an answer at a wrong place, or an answer on a robot-free
  frame.
- **evaluation** (second renderer seeds 0+, the earlier tables' frames) and **check** (second
  renderer seeds 300,000+; own camera seeds 29,000+): both picks and the shipped rule,
  nothing chosen on them.

Each frame goes once through the cascade with the net's whole-frame pass always run (no early
exit) and every candidate recorded with its presence and CNR; a rule's answer is then read off
the candidates (:func:`autonav.perception.cascade.accepts`, :func:`robot_score`). The radius
hint is left at 8 px, as a user who does not know the robot's size leaves it. A rule that
were shipped would be measured again through ``autonav detect``'s own path
(``bench_detector_domains.py``), early exit included; neither pick was (README, issue 15).

    python experiments/cascade_rule_operating_point.py --n 60 --n-own 120 --jobs 2   # ~7 min on 2 cores
    python experiments/cascade_rule_operating_point.py --rescore                       # the saved frames again
"""

from __future__ import annotations

import argparse
import functools
import itertools
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_xray  # noqa: E402
from bench_detector_domains import read_as_user  # noqa: E402
from cascade_own import own_frame  # noqa: E402

P_THRESHOLD = (0.8, 0.85, 0.9, 0.95, 0.98, 0.99)
P_FLOOR = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
CNR_ACCEPT = (3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 15.0, 20.0, 30.0, 1e9)  # 1e9: none on contrast alone
SHIPPED = (0.8, 0.05, 4.0)
OUT = Path("experiments/out/detector/cascade_rule")


def _cands(det, image: np.ndarray, truth_px, radius_px: float) -> list[dict]:
    out = det(image)
    rows = []
    for c in out.candidates:
        err = None if truth_px is None else float(np.hypot(*(np.asarray(c.center_px) - truth_px)))
        rows.append(
            {"presence": float(c.presence), "cnr": float(c.cnr), "near": err is not None and err <= max(3.0, radius_px)}
        )
    return rows


@functools.cache
def _detector():  # one per process (an ONNX session)
    from autonav.perception.cascade import CascadeDetector, CascadeSettings

    return CascadeDetector(CascadeSettings(radius_px=8.0, calibration=None, early_exit_score=None))


def _foreign(job: tuple[str, int]) -> dict:
    domain, seed = job
    data, suffix, truth = foreign_xray.render(domain, seed)
    img = read_as_user(data, suffix)
    return {
        "source": "foreign",
        "chain": domain,
        "seed": seed,
        "kind": truth.kind,
        "cnr": truth.cnr,
        "cands": _cands(_detector(), img, truth.center_px, float(truth.radius_px)),
    }


def _own(seed: int) -> dict:
    from autonav.perception.cascade import measure_cnr

    image, truth, kind, radius_px = own_frame(seed)
    cnr = None if truth is None else measure_cnr(image, float(truth[0]), float(truth[1]), radius_px)
    return {
        "source": "own",
        "chain": "own",
        "seed": seed,
        "kind": None if truth is None else kind,
        "cnr": cnr,
        "cands": _cands(_detector(), image, truth, radius_px),
    }


def decide(cands: list[dict], rule: tuple[float, float, float]) -> dict | None:
    """The winner under (presence_threshold, presence_floor, cnr_accept), as CascadeDetector picks it."""
    from autonav.perception.cascade import CascadeSettings, accepts, robot_score

    p_thr, floor, c_acc = rule
    s = CascadeSettings(presence_threshold=p_thr, presence_floor=min(floor, p_thr), cnr_accept=c_acc)
    acc = [c for c in cands if accepts(c["presence"], c["cnr"], s)]
    return max(acc, key=lambda c: robot_score(c["presence"], c["cnr"])) if acc else None


def score(frames: list[dict], rule: tuple[float, float, float]) -> dict:
    vis = missed = wrong = free = false = 0
    for f in frames:
        w = decide(f["cands"], rule)
        if f["kind"] is None:
            free += 1
            false += w is not None
            continue
        visible = f["cnr"] is not None and f["cnr"] >= 3.0
        vis += visible
        if w is not None and not w["near"]:
            wrong += 1
        if visible and (w is None or not w["near"]):
            missed += 1
    return {
        "visible": vis,
        "missed": missed,
        "wrong": wrong,
        "robot_free": free,
        "false": false,
        "errors": missed + wrong + false,
    }


def _map(fn, work, jobs):
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as ex:
            return list(ex.map(fn, work, chunksize=2))
    return [fn(w) for w in work]


def _line(name: str, rule: tuple[float, float, float], s: dict) -> str:
    return (
        f"{name:9s} {rule[0]:5.2f} {rule[1]:5.2f} {min(rule[2], 999):6.0f} {s['visible']:7d} {s['missed']:6d} {s['wrong']:5d} "
        f"{s['robot_free']:4d} {s['false']:8d} {1000.0 * s['false'] / max(1, s['robot_free']):6.0f} {s['errors']:6d}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=60, help="second-renderer frames per chain and split")
    ap.add_argument("--n-own", type=int, default=120, help="own-camera frames per split")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--rescore", action="store_true", help="score the frames already in OUT/frames.json again")
    a = ap.parse_args()
    t0 = time.time()
    if a.rescore:
        saved = json.loads((a.out / "frames.json").read_text())
        foreign, own = saved["foreign"], saved["own"]
    else:
        foreign = {
            name: _map(_foreign, [(d, seed + i) for d in foreign_xray.DOMAINS for i in range(a.n)], a.jobs)
            for name, seed in (("tune", 500_000), ("eval", 0), ("check", 300_000))
        }
        own = {
            name: _map(_own, [seed + i for i in range(a.n_own)], a.jobs)
            for name, seed in (("tune", 9000), ("check", 29_000))
        }
    rules = [r for r in itertools.product(P_THRESHOLD, P_FLOOR, CNR_ACCEPT) if r[1] <= r[0]]
    tune = foreign["tune"] + own["tune"]
    graded = sorted(((score(tune, r), r) for r in rules), key=lambda t: (t[0]["errors"], t[0]["missed"], t[1]))
    best = graded[0][1]
    # The issue ranks "no visible robot missed" first: the fewest errors among the rules that
    # miss no more visible robots of the tuning splits than the shipped one.
    limit = score(tune, SHIPPED)["missed"]
    kept = [t for t in graded if t[0]["missed"] <= limit]
    best_no_more_missed = kept[0][1]
    head = (
        f"{'frames':9s} {'p_thr':>5s} {'floor':>5s} {'cnr_acc':>6s} {'visible':>7s} {'missed':>6s} {'wrong':>5s} "
        f"{'free':>4s} {'answered':>8s} {'FP/1k':>6s} {'errors':>6s}"
    )
    lines = [
        f"# default cascade (heatmap_v1, fixed rule, no early exit), radius hint 8 px; {a.n} frames per chain "
        f"of the second renderer and {a.n_own} of the own camera per split; {time.time() - t0:.0f} s",
        "",
        "## tuning splits (second renderer 500,000+ and own camera 9,000+): the 12 best rules and the shipped one",
        head,
    ]
    shown = [r for _, r in graded[:12]] + ([SHIPPED] if SHIPPED not in [r for _, r in graded[:12]] else [])
    for r in shown:
        lines.append(_line("both", r, score(tune, r)))
    lines += ["", "## ... and the 6 best that miss no more visible robots than the shipped rule", head]
    lines += [_line("both", r, sc) for sc, r in kept[:6]]
    lines += [
        "",
        f"fewest errors: presence_threshold={best[0]}, presence_floor={best[1]}, cnr_accept={best[2]:g}",
        f"fewest errors, no more missed: presence_threshold={best_no_more_missed[0]}, "
        f"presence_floor={best_no_more_missed[1]}, cnr_accept={best_no_more_missed[2]:g}",
        "",
    ]
    picks = [SHIPPED] + [r for r in (best, best_no_more_missed) if r != SHIPPED]
    for title, sets in (
        ("tuning (chosen here)", [("foreign", foreign["tune"]), ("own", own["tune"])]),
        ("evaluation, second renderer seeds 0+ (not chosen on)", [("foreign", foreign["eval"])]),
        (
            "check, second renderer 300,000+ and own camera 29,000+ (not chosen on)",
            [("foreign", foreign["check"]), ("own", own["check"])],
        ),
    ):
        lines += [f"## {title}", head]
        for name, frames in sets:
            chains = sorted({f["chain"] for f in frames}, key=lambda c: (c == "own", c))
            for ch in chains + (["all"] if len(chains) > 1 else []):
                sub = frames if ch == "all" else [f for f in frames if f["chain"] == ch]
                for r in picks:
                    lines.append(_line(ch if ch != "all" else f"{name}", r, score(sub, r)))
        lines.append("")
    text = "\n".join(lines)
    print(text)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "table.txt").write_text(text + "\n")
    if not a.rescore:
        (a.out / "frames.json").write_text(json.dumps({"foreign": foreign, "own": own}))


if __name__ == "__main__":
    main()
