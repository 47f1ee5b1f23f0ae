"""The detector on frames from a renderer it never saw: per domain, per robot kind.

Frames come from ``experiments/foreign_xray.py`` (written apart from the simulator's camera
and the first training crops; the packaged default net never saw it, and the
leave-one-domain-out nets of ``detector_lodo.py`` are judged here only on the domains they did
not train on; evaluation seeds 0+), are saved as the files a user would
bring (8-bit PNG, 12/16-bit PNG, colour JPEG) and read back through ``autonav detect``'s own
path (:func:`autonav.perception.sources.read_image`, then
:func:`autonav.perception.cascade.image_detector`), with the radius hint a user who does not
know the robot's size in px leaves at its default (8 px; ``--hint truth`` gives the true one).

A detection *hits* when it lies within max(3 px, the robot's radius) of the truth. Reported per
domain and detector: robots with CNR >= 3 (the issue's "plainly visible") and how many of them
were missed, the centre error (median, p95) of hits on them, detections at a wrong place, and
false detections on robot-free frames (per 1,000).

    python experiments/bench_detector_domains.py --n 200 --jobs 2     # ~5 min on 2 cores
    python experiments/bench_detector_domains.py --n 40 --hint truth
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_xray  # noqa: E402

DETECTORS = ("cascade", "learned", "classical")
OUT = Path("experiments/out/perception")


MODEL: list[Path | None] = [None]  # the net's ONNX file (--model), set in each worker


@functools.cache
def _detector(name: str, radius_px: float):  # one per process, kind and size (an ONNX session each)
    from autonav.perception.cascade import image_detector

    return image_detector(name, radius_px, model_path=MODEL[0])


def _init(model: str | None) -> None:
    from autonav.perception.learned import resolve_model

    MODEL[0] = None if model is None else resolve_model(model)


def read_as_user(data: bytes, suffix: str) -> np.ndarray:
    """An encoded frame saved as the file a user would bring and read back as ``autonav detect`` does."""
    from autonav.perception.sources import _grey, read_image

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"frame{suffix}"
        path.write_bytes(data)
        return _grey(read_image(path), False, str(path))


def centre_error(d, truth) -> tuple[float | None, bool]:
    """A detection's distance from the true centre, px (None: no answer or no robot), and whether
    it hits: within max(3 px, the robot's radius)."""
    if d.center_px is None or truth.center_px is None:
        return None, False
    err = float(np.hypot(*(np.asarray(d.center_px) - truth.center_px)))
    return err, err <= max(3.0, float(truth.radius_px))


def _one(job: tuple[str, int, str, int | None, tuple[str, ...]]) -> list[dict]:
    from autonav.errors import AutonavError

    domain, seed, hint, robot_forced, detectors = job
    data, suffix, truth = foreign_xray.render(domain, seed, robot=None if robot_forced is None else bool(robot_forced))
    rows = []
    img = read_as_user(data, suffix)
    radius = truth.radius_px if (hint == "truth" and truth.kind) else 8.0
    for name in detectors:
        try:
            det = _detector(name, float(radius))
            t0 = time.perf_counter()
            d = det(img)
            ms = (time.perf_counter() - t0) * 1e3
        except AutonavError as exc:  # a refusal is a miss, and said
            rows.append({"domain": domain, "seed": seed, "detector": name, "error": str(exc)})
            continue
        err, hit = centre_error(d, truth)
        rows.append(
            {
                "domain": domain,
                "seed": seed,
                "detector": name,
                "kind": truth.kind,
                "radius_px": truth.radius_px,
                "cnr": truth.cnr,
                "found": d.center_px is not None,
                "error_px": err,
                "hit": hit,
                "confidence": d.confidence,
                "ms": ms,
            }
        )
    return rows


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    keys = sorted(
        {(r["domain"], r["detector"]) for r in rows},
        key=lambda k: (foreign_xray.DOMAINS.index(k[0]), DETECTORS.index(k[1])),
    )
    for dom, det in keys + [("all", d) for d in DETECTORS if any(r["detector"] == d for r in rows)]:
        rs = [r for r in rows if (dom == "all" or r["domain"] == dom) and r["detector"] == det and "found" in r]
        rob = [r for r in rs if r["kind"]]
        vis = [r for r in rob if r["cnr"] >= 3.0]
        free = [r for r in rs if not r["kind"]]
        hits = [r for r in vis if r["hit"]]
        errs = np.array([r["error_px"] for r in hits]) if hits else np.array([np.nan])
        out.append(
            {
                "domain": dom,
                "detector": det,
                "robots": len(rob),
                "visible": len(vis),
                "visible_missed": len(vis) - len(hits),
                "visible_missed_bead": sum(1 for r in vis if not r["hit"] and r["kind"] == "bead"),
                "visible_missed_helix": sum(1 for r in vis if not r["hit"] and r["kind"] == "helix"),
                "err_median_px": float(np.nanmedian(errs)),
                "err_p95_px": float(np.nanpercentile(errs, 95)),
                "wrong_place": sum(1 for r in rob if r["found"] and not r["hit"]),
                "found_all_robots": sum(1 for r in rob if r["hit"]),
                "robot_free": len(free),
                "false_per_1000": 1000.0 * sum(1 for r in free if r["found"]) / max(1, len(free)),
                "ms_p50": float(np.median([r["ms"] for r in rs])) if rs else float("nan"),
                "refused": sum(
                    1 for r in rows if r["detector"] == det and "error" in r and (dom == "all" or r["domain"] == dom)
                ),
            }
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="frames per domain")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--hint", choices=["default", "truth"], default="default")
    ap.add_argument("--domains", default=",".join(foreign_xray.DOMAINS))
    ap.add_argument(
        "--model", default=None, help="the net: an ONNX file or a packaged model's name (default heatmap_v1)"
    )
    ap.add_argument("--detectors", default=",".join(DETECTORS))
    ap.add_argument(
        "--robot-free", action="store_true", help="every frame without a robot (for the false-detection rate)"
    )
    ap.add_argument("--out", type=Path, default=OUT / "domains.json")
    a = ap.parse_args()
    dets = tuple(a.detectors.split(","))
    if not set(dets) <= set(DETECTORS):
        ap.error(f"--detectors: of {','.join(DETECTORS)}")
    forced = 0 if a.robot_free else None
    jobs = [(d, a.seed + i, a.hint, forced, dets) for d in a.domains.split(",") for i in range(a.n)]
    t0 = time.time()
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs, initializer=_init, initargs=(a.model,)) as ex:
            rows = [r for rs in ex.map(_one, jobs, chunksize=4) for r in rs]
    else:
        _init(a.model)
        rows = [r for j in jobs for r in _one(j)]
    table = summarize(rows)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    model = str(a.model) if a.model else "packaged"
    a.out.write_text(
        json.dumps({"hint": a.hint, "n_per_domain": a.n, "model": model, "summary": table, "rows": rows}, indent=1)
    )
    print(f"# foreign renderer, {a.n} frames per domain, radius hint {a.hint}, model {model}; {time.time() - t0:.0f} s")
    print(
        f"{'domain':9s} {'detector':9s} {'visible':>7s} {'missed':>6s} {'bead':>4s} {'helix':>5s} "
        f"{'med px':>6s} {'p95 px':>6s} {'wrong':>5s} {'free':>4s} {'FP/1k':>6s} {'p50 ms':>6s}"
    )
    for t in table:
        print(
            f"{t['domain']:9s} {t['detector']:9s} {t['visible']:7d} {t['visible_missed']:6d} "
            f"{t['visible_missed_bead']:4d} {t['visible_missed_helix']:5d} {t['err_median_px']:6.2f} "
            f"{t['err_p95_px']:6.2f} {t['wrong_place']:5d} {t['robot_free']:4d} {t['false_per_1000']:6.0f} {t['ms_p50']:6.1f}"
        )


if __name__ == "__main__":
    main()
