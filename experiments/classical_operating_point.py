"""The classical detector's surround check and threshold, chosen on a tuning split, judged apart.

The classical detector's confidence is the lesser of its matched filter's signal-to-noise ratio
and a check that the place is darker than both of its neighbours two radii away
(``ClassicalSettings.surround``: ``point``, disc means at the peak, or ``map``, the cascade's
surround-contrast map on a patch). The two forms are different operating points at one
threshold, so the form and the threshold are chosen together here, on frames of the second
renderer (``foreign_xray.py``) that neither the evaluation nor the check uses:

- **tuning** seeds (``--seed-tune``, default 500,000+): every (form, threshold) on the grid is
  scored, and the one with the fewest errors wins. An error is a visible robot (CNR >= 3)
  missed, an answer at a wrong place (robot frames) or an answer on a robot-free frame: each is
  a frame on which a user would be misled or left without the robot.
- **evaluation** seeds (``--seed-eval``, 0+, the ones the earlier tables use) and **check**
  seeds (``--seed-check``, 300,000+): the winner and every form at the earlier threshold (6),
  reported per acquisition chain. Nothing is chosen on them.

Each frame is rendered once, saved and read back as a user's file (as
``bench_detector_domains.py`` does), with the robot's true radius given (``--hint truth`` there),
and run through every form at a threshold near 0. A detector's answer does not depend on its
threshold except in whether it is given, so any threshold's outcome is read off the
confidence afterwards.

    python experiments/classical_operating_point.py --n 60 --jobs 2     # ~8 min on 2 cores
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_xray  # noqa: E402
from bench_detector_domains import centre_error, read_as_user  # noqa: E402
from cascade_own import own_frame  # noqa: E402

FORMS = ("point", "map")
THRESHOLDS = tuple(float(t) for t in np.arange(3.0, 12.01, 0.5))
EARLIER = 6.0  # ClassicalSettings.threshold before this choice (the point form was chosen there)
OUT = Path("experiments/out/detector/classical_operating_point")


def _one(job: tuple[str, int, tuple[str, ...]]) -> list[dict]:
    from autonav.perception.detect import ClassicalDetector, ClassicalSettings

    domain, seed, forms = job
    if domain == "own":  # the simulator's camera (cascade_own.py's frames)
        from autonav.perception.cascade import measure_cnr

        img, centre, kind, radius = own_frame(seed)
        cnr = None if centre is None else measure_cnr(img, float(centre[0]), float(centre[1]), radius)
        truth = SimpleNamespace(kind=None if centre is None else kind, center_px=centre, radius_px=radius, cnr=cnr)
    else:
        data, suffix, truth = foreign_xray.render(domain, seed)
        img = read_as_user(data, suffix)
    r = float(truth.radius_px) if truth.kind else 8.0
    rows = []
    for form in forms:
        # As image_detector builds it, with a threshold low enough that every peak is answered.
        det = ClassicalDetector(
            ClassicalSettings(robot_radius_px=r, background_sigma_px=max(3 * r, r + 1), threshold=1e-9, surround=form)
        )
        d = det(img)
        err, near = centre_error(d, truth)
        rows.append(
            {
                "domain": domain,
                "seed": seed,
                "form": form,
                "kind": truth.kind,
                "cnr": truth.cnr,
                "confidence": float(d.confidence),
                "error_px": err,
                "near": near,
            }
        )
    return rows


def score(rows: list[dict], form: str, threshold: float) -> dict:
    """Counts at one (form, threshold): visible missed, wrong place, robot-free answered, errors."""
    rs = [r for r in rows if r["form"] == form]
    said = [r for r in rs if r["confidence"] >= threshold]
    vis = [r for r in rs if r["kind"] and r["cnr"] is not None and r["cnr"] >= 3.0]
    missed = sum(1 for r in vis if not (r["confidence"] >= threshold and r["near"]))
    wrong = sum(1 for r in said if r["kind"] and not r["near"])
    free = [r for r in rs if not r["kind"]]
    false = sum(1 for r in free if r["confidence"] >= threshold)
    hits = [r["error_px"] for r in said if r in vis and r["near"]]
    return {
        "form": form,
        "threshold": threshold,
        "visible": len(vis),
        "missed": missed,
        "wrong": wrong,
        "robot_free": len(free),
        "false": false,
        "false_per_1000": 1000.0 * false / max(1, len(free)),
        "errors": missed + wrong + false,
        "err_median_px": float(np.median(hits)) if hits else float("nan"),
        "err_p95_px": float(np.percentile(hits, 95)) if hits else float("nan"),
    }


def _run(
    seed0: int, n: int, forms: tuple[str, ...], jobs: int, domains: tuple[str, ...] = foreign_xray.DOMAINS
) -> list[dict]:
    work = [(d, seed0 + i, forms) for d in domains for i in range(n)]
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as ex:
            return [r for rs in ex.map(_one, work, chunksize=4) for r in rs]
    return [r for j in work for r in _one(j)]


def _table(title: str, rows: list[dict], points: list[tuple[str, float]]) -> list[str]:
    lines = [
        f"## {title}",
        f"{'chain':9s} {'form':5s} {'thr':>4s} {'visible':>7s} {'missed':>6s} "
        f"{'wrong':>5s} {'free':>4s} {'answered':>8s} {'FP/1k':>6s} {'errors':>6s} {'med px':>6s} {'p95 px':>6s}",
    ]
    doms = [d for d in (*foreign_xray.DOMAINS, "own") if any(r["domain"] == d for r in rows)]
    for dom in doms + (["all"] if len(doms) > 1 else []):
        sub = rows if dom == "all" else [r for r in rows if r["domain"] == dom]
        for form, thr in points:
            s = score(sub, form, thr)
            lines.append(
                f"{dom:9s} {form:5s} {thr:4.1f} {s['visible']:7d} {s['missed']:6d} {s['wrong']:5d} "
                f"{s['robot_free']:4d} {s['false']:8d} {s['false_per_1000']:6.0f} {s['errors']:6d} "
                f"{s['err_median_px']:6.2f} {s['err_p95_px']:6.2f}"
            )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=60, help="frames per chain and split")
    ap.add_argument("--seed-tune", type=int, default=500_000)
    ap.add_argument("--seed-eval", type=int, default=0)
    ap.add_argument("--seed-check", type=int, default=300_000)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--n-own", type=int, default=0, help="own-camera frames (seeds 29,000+) as a further check")
    ap.add_argument("--own-only", action="store_true", help="only the own-camera check (OUT/own.txt)")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args()
    t0 = time.time()
    if a.own_only:
        own = _run(29_000, a.n_own, FORMS, a.jobs, ("own",))
        points = [("map", 5.0), ("point", EARLIER), ("map", EARLIER)]
        text = "\n".join(
            [
                f"# classical detector, own camera seeds 29,000+, {a.n_own} frames, radius given; {time.time() - t0:.0f} s"
            ]
            + _table("own camera check (not chosen on): the chosen pair and both forms at 6", own, points)
        )
        print(text)
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "own.txt").write_text(text + "\n")
        return
    splits = {
        name: _run(seed, a.n, FORMS, a.jobs)
        for name, seed in (("tune", a.seed_tune), ("eval", a.seed_eval), ("check", a.seed_check))
    }
    grid = [score(splits["tune"], f, t) for f in FORMS for t in THRESHOLDS]
    # Fewest errors; ties to fewer misses (a missed robot stops the loop), then the lower threshold.
    best = min(grid, key=lambda s: (s["errors"], s["missed"], s["threshold"]))
    chosen = (best["form"], best["threshold"])
    points = [chosen] + [(f, EARLIER) for f in FORMS if (f, EARLIER) != chosen]
    lines = [
        f"# classical detector, second renderer, {a.n} frames per chain and split, radius given; "
        f"{time.time() - t0:.0f} s",
        "",
        "## tuning split: errors (missed + wrong + robot-free answered)",
        f"{'thr':>4s} " + " ".join(f"{f:>22s}" for f in FORMS),
    ]
    for t in THRESHOLDS:
        cells = []
        for f in FORMS:
            s = score(splits["tune"], f, t)
            cells.append(f"{s['errors']:4d} ({s['missed']:3d}/{s['wrong']:3d}/{s['false']:3d})")
        lines.append(f"{t:4.1f} " + " ".join(f"{c:>22s}" for c in cells))
    lines += ["", f"chosen on the tuning split: surround={chosen[0]!r}, threshold={chosen[1]:.1f}", ""]
    lines += _table(f"tuning seeds {a.seed_tune}+ (chosen here)", splits["tune"], points) + [""]
    lines += _table(f"evaluation seeds {a.seed_eval}+ (not chosen on)", splits["eval"], points) + [""]
    lines += _table(f"check seeds {a.seed_check}+ (not chosen on)", splits["check"], points)
    text = "\n".join(lines)
    print(text)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "table.txt").write_text(text + "\n")
    (a.out / "rows.json").write_text(json.dumps({"chosen": chosen, "splits": splits}, indent=0))


if __name__ == "__main__":
    main()
