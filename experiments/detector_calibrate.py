"""Calibrate the cascade's score on acquisition chains the net never saw (issue 15).

For each leave-one-domain-out fold of ``experiments/detector_lodo.py``, the fold's net runs the
cascade (with the fixed rule, so every candidate is weighed) on *calibration* frames of its
held-out chains (seeds 20,000 and up: neither the training seeds of
``detector_data_foreign.py`` nor the evaluation seeds of ``bench_detector_domains.py``). Every
candidate is recorded with its evidence (the net's presence, the CNR measured in the frame) and
whether it is the robot (within max(3 px, its radius) of the truth). Half the frames are
searched with the default radius hint (8 px, a guess: no size term), half with the robot's
radius known to within a quarter, so that the fit learns what a candidate's size against a
known radius says.

A logistic model of P(robot | presence, CNR) (:class:`autonav.perception.cascade.Calibration`)
is fitted to the pooled candidates by maximum likelihood, and the threshold is the least
probability that keeps every robot-free calibration frame empty while finding the most robots.
Printed: the fit, the expected calibration error (10 equal-width bins) of the winner's score
before and after, and the robots found and false detections at the threshold; the reliability
diagram goes to ``reliability.png``, the calibration to ``--out`` (the JSON the cascade reads
beside its model).

    python experiments/detector_calibrate.py --n 60 --jobs 2 --out autonav/models/heatmap_v2.cascade.json
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cascade_own  # noqa: E402
import foreign_xray  # noqa: E402
from bench_detector_domains import read_as_user  # noqa: E402
from detector_lodo import FOLDS  # noqa: E402

SEED0 = 20_000
KEYS = ("presence", "cnr", "size_ratio")
OWN_SEED0 = 10_000  # cascade_own.py reports on 9000+; the training crops used 1000-8999


@functools.cache
def _cascade(model: str, hint_px: float, known: bool):
    from autonav.perception.cascade import CascadeDetector, CascadeSettings

    return CascadeDetector(
        CascadeSettings(radius_px=hint_px, radius_known=known, model_path=Path(model), calibration=None)
    )


def _frame(job: tuple[str, str, int]) -> dict:
    model, domain, seed = job
    data, suffix, truth = foreign_xray.render(domain, SEED0 + seed)
    img = read_as_user(data, suffix)
    # Half the frames with the default hint (a user who does not know the size), half with the
    # robot's size known to within a quarter (one who does); robot-free frames alike.
    rng = np.random.default_rng([SEED0, seed])
    r_true = truth.radius_px if truth.kind else float(np.exp(rng.uniform(np.log(2.0), np.log(16.0))))
    hint = 8.0 if seed % 2 == 0 else round(float(np.clip(r_true * rng.uniform(0.8, 1.25), 1.0, 40.0)), 1)
    known = seed % 2 == 1
    d = _cascade(model, hint, known)(img)
    cands = []
    for c in d.candidates:
        hit = truth.center_px is not None and math.dist(c.center_px, truth.center_px) <= max(3.0, truth.radius_px)
        ratio = c.radius_px / hint if known else None
        cands.append({"presence": c.presence, "cnr": c.cnr, "size_ratio": ratio, "robot": bool(hit)})
    return {"domain": domain, "kind": truth.kind, "cnr": truth.cnr, "hint_px": hint, "cands": cands}


def features(presence: np.ndarray, cnr: np.ndarray, size_ratio: np.ndarray) -> np.ndarray:
    """(n, 5): 1, u, v, u v, s as :class:`Calibration` uses them."""
    pr = np.clip(presence, 1e-9, 1 - 1e-9)
    u = np.clip(np.log(pr / (1 - pr)), -10, 10)
    v = np.log(np.maximum(cnr, 0.1))
    known = np.isfinite(size_ratio)
    sz = np.where(known, np.abs(np.log2(np.maximum(np.nan_to_num(size_ratio, nan=1.0), 1e-3))), 0.0)
    return np.stack([np.ones_like(u), u, v, u * v, sz], axis=1)


def fit(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Maximum-likelihood logistic coefficients (a little L2 on all but the intercept)."""

    def nll(c: np.ndarray) -> tuple[float, np.ndarray]:
        t = x @ c
        p = 1 / (1 + np.exp(-t))
        loss = float(np.sum(np.logaddexp(0, t) - y * t)) + 1e-3 * float(c[1:] @ c[1:])
        g = x.T @ (p - y) + 2e-3 * np.r_[0.0, c[1:]]
        return loss, g

    return minimize(nll, np.zeros(x.shape[1]), jac=True, method="L-BFGS-B").x


def main() -> None:
    from autonav.perception.cascade import robot_score

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=Path("experiments/out/detector/lodo"))
    ap.add_argument("--n", type=int, default=60, help="calibration frames per domain")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument(
        "--own",
        type=int,
        default=0,
        help="also this many frames of the simulator's camera (experiments/cascade_own.py's frames, seeds "
        f"{OWN_SEED0}+, half with the robot's size known), judged by the net trained on every chain: "
        "no net here trained on that camera's frames",
    )
    ap.add_argument("--out", type=Path, default=Path("experiments/out/detector/lodo/calibration.json"))
    a = ap.parse_args()
    jobs = [
        (str(a.models / f"heatmap_lodo_{f}.onnx"), d, i) for f, doms in FOLDS.items() for d in doms for i in range(a.n)
    ]
    with ProcessPoolExecutor(a.jobs) as ex:
        frames = list(ex.map(_frame, jobs, chunksize=4))
        if a.own:
            net = str(a.models / "heatmap_lodo_all.onnx")
            own = [(s, "truth" if s % 2 else "default", net) for s in range(OWN_SEED0, OWN_SEED0 + a.own)]
            for r in ex.map(cascade_own._frame, own, chunksize=2):
                frames.append({"domain": "own", "kind": r["kind"], "cnr": r["cnr"] or 0.0, "cands": r["cands"]})
    cands = [c for f in frames for c in f["cands"]]
    x = features(*(np.array([np.nan if c[k] is None else c[k] for c in cands], float) for k in KEYS))
    y = np.array([c["robot"] for c in cands], float)
    coef = fit(x, y)

    def prob(c: dict) -> float:
        t = float((features(*(np.array([np.nan if c[k] is None else c[k]], float) for k in KEYS)) @ coef)[0])
        return float(1 / (1 + np.exp(-t)))

    # The winner of each frame (highest score) and whether it is the robot, before and after.
    report = {}
    for name, score in (("fixed rule", lambda c: robot_score(c["presence"], c["cnr"])), ("calibrated", prob)):
        conf, ok = [], []
        for f in frames:
            if f["cands"]:
                w = max(f["cands"], key=score)
                conf.append(score(w))
                ok.append(w["robot"])
        e, rows = cascade_own.ece(np.array(conf), np.array(ok, float))
        report[name] = {"ece": e, "bins": rows}
        print(f"{name:10s}: ECE {e:.3f} over {len(conf)} frames' winners")
    # Threshold: every robot-free frame empty, the most robots found.
    free_top = [max((prob(c) for c in f["cands"]), default=0.0) for f in frames if f["kind"] is None]
    t = min(0.99, max(0.5, max(free_top, default=0.0) + 1e-3))
    vis = [f for f in frames if f["kind"] is not None and f["cnr"] >= 3.0]
    found = sum(
        1 for f in vis if f["cands"] and max(f["cands"], key=prob)["robot"] and prob(max(f["cands"], key=prob)) >= t
    )
    print(f"coef {np.round(coef, 4).tolist()}; threshold {t:.3f}")
    print(f"at it: {found}/{len(vis)} robots with CNR >= 3 found, 0/{len(free_top)} robot-free frames answered")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(
        json.dumps(
            {
                "coef": [round(float(c), 5) for c in coef],
                "threshold": round(t, 4),
                "source": f"experiments/detector_calibrate.py --n {a.n} --own {a.own}: {len(frames)} frames of "
                f"held-out chains (seeds {SEED0}+)"
                + (f" and of the simulator's camera (seeds {OWN_SEED0}+)" if a.own else "")
                + f", {len(cands)} candidates",
                "report": report,
            },
            indent=1,
        )
        + "\n"
    )
    _diagram(report, a.out.with_name("reliability.png"))
    a.out.with_name("calibration_frames.json").write_text(json.dumps(frames))


def _diagram(report: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot([0, 1], [0, 1], "k:", lw=1, label="perfect")
    for name, r in report.items():
        b = np.array(r["bins"])
        ax.plot(b[:, 0], b[:, 1], "o-", label=f"{name} (ECE {r['ece']:.2f})")
    ax.set_xlabel("winner's score (probability it is the robot)")
    ax.set_ylabel("share of winners that are the robot")
    ax.set_title("Cascade on held-out acquisition chains")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
