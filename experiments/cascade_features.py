"""The cascade's score from presence, contrast and shape, judged leave-one-chain-out (issue 15).

The cascade (``autonav.perception.cascade``) weighs every candidate with the net's presence,
the contrast-to-noise ratio measured in the frame and the blob's shape (roundness, elongation,
length against its radius, whether it runs on into a line or a rim). This script fits the
logistic map from that evidence to P(robot) (:class:`autonav.perception.cascade.Calibration`)
and judges it on acquisition chains it was not fitted on:

* ``dump``: candidates of the cascade (no calibration, every candidate kept) with their
  evidence and whether each is the robot (within max(3 px, its radius) of the truth), on
  frames of the second renderer (``foreign_xray.py``; evaluation seeds 0+ and 100,000+
  robot-free, as ``bench_detector_domains.py``) and of the simulator's camera
  (``cascade_own.py``; fitting seeds 10,000+, evaluation seeds 9,000+). With the packaged net
  (``heatmap_v1``, which never saw this renderer) the fitting frames are seeds 1,000,000+
  and 1,100,000+ robot-free; with ``--models`` (the leave-one-domain-out nets of
  ``detector_lodo.py``, each chain judged by the net that never saw it, the simulator's
  camera by ``heatmap_v2``) they are 20,000+ and 30,000+, since the fold nets trained on the
  first. The radius hint is 8 px, as a user would leave it, or with ``--hint truth`` the
  robot's own.
* ``fit``: for each of the six chains, a fit on the *other five* chains, with the threshold
  set there (the least probability above every winner of their robot-free frames), judged
  on that chain's evaluation frames. Printed per chain: visible robots (CNR >= 3) missed
  (beads, helices), wrong places, false detections on robot-free frames, the centre error of
  hits and the expected calibration error of the winner's score (reliability diagram beside
  the table). The simulator's camera is left out of the fit (it is the nets' own training
  camera) and is judged with the fit on all six, which is the one shipped (``--write``).

Each chain's figures come from a map fitted without it and, with ``--models``, a net trained
without it.

    python experiments/cascade_features.py dump --dir $D --models $LODO     # ~20 min on 2 cores
    python experiments/cascade_features.py fit --dir $D --out experiments/out/detector/features/lodo_nets \
        --write autonav/models/heatmap_v2.cascade.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_xray  # noqa: E402
from bench_detector_domains import read_as_user  # noqa: E402
from detector_lodo import FOLDS  # noqa: E402

OUT = Path("experiments/out/detector/features")
HINT_PX = 8.0


def _foreign(job: tuple[str, int, bool | None, bool, str | None]) -> dict:
    from autonav.perception.cascade import CascadeDetector, CascadeSettings

    dom, seed, robot, known, model = job
    data, suffix, t = foreign_xray.render(dom, seed, robot=robot)
    # A user who knows the robot's size gives it; without a robot in view, the size of theirs.
    hint = (t.radius_px if t.kind else float(np.random.default_rng(seed).uniform(3.0, 14.0))) if known else HINT_PX
    path = None if model is None else Path(model)
    det = CascadeDetector(
        CascadeSettings(radius_px=hint, radius_known=known, max_candidates=10, calibration=None, model_path=path)
    )
    d = det(read_as_user(data, suffix))
    return _record(dom, seed, t.kind, t.radius_px, t.cnr, t.center_px, d.candidates, hint if known else None)


def _own(job: tuple[int, bool, str | None]) -> dict:
    import cascade_own

    seed, known, model = job
    r = cascade_own._frame((seed, "truth" if known else "default", model))
    cands = [
        {
            **{k: c[k] for k in ("presence", "cnr", "radius_px", "roundness", "elongation", "length_px", "extended")},
            "size_ratio": c["size_ratio"],
            "robot": bool(c["robot"]),
            "error_px": c["error_px"],
        }
        for c in r["cands"]
        if c["cnr"] >= 0.5  # the cascade's own least CNR (cascade_own keeps every candidate)
    ]
    return {
        "domain": "own",
        "seed": seed,
        "kind": r["kind"],
        "radius_px": r["radius_px"],
        "cnr": r["cnr"] or 0.0,
        "cands": cands,
    }


def _record(dom, seed, kind, radius, cnr, center, candidates, hint: float | None) -> dict:
    cands = []
    for c in candidates:
        err = None if center is None else float(math.hypot(*(np.asarray(c.center_px) - center)))
        cands.append(
            {
                "presence": c.presence,
                "cnr": c.cnr,
                "radius_px": c.radius_px,
                "roundness": c.roundness,
                "elongation": c.elongation,
                "length_px": c.length_px,
                "extended": c.extended,
                "size_ratio": None if hint is None else c.radius_px / hint,
                "robot": err is not None and err <= max(3.0, radius),
                "error_px": err,
            }
        )
    return {"domain": dom, "seed": seed, "kind": kind, "radius_px": radius, "cnr": cnr, "cands": cands}


def dump(a: argparse.Namespace) -> None:
    from autonav.perception.learned import resolve_model

    a.dir.mkdir(parents=True, exist_ok=True)
    k = a.hint == "truth"
    # Fitting frames: seeds no net trained on. The packaged heatmap_v1 never saw this renderer,
    # so the training seeds will do; the fold nets and heatmap_v2 trained on those, so for them
    # the fit takes detector_calibrate.py's seeds.
    never_saw = a.models is None and a.model in (None, "heatmap_v1")
    f0, f1 = (1_000_000, 1_100_000) if never_saw else (20_000, 30_000)
    one = None if a.model is None else str(resolve_model(a.model))
    net = {
        d: one if a.models is None else str(a.models / f"heatmap_lodo_{f}.onnx") for f, ds in FOLDS.items() for d in ds
    }
    own_net = one
    if a.models is not None:  # the net of every chain; the packaged heatmap_v2 is one, made the same way
        own_net = str(a.models / "heatmap_lodo_all.onnx")
        if not Path(own_net).is_file():
            own_net = "heatmap_v2"
    sets = {
        "fit": [(d, f0 + i, None, k, net[d]) for d in foreign_xray.DOMAINS for i in range(a.n_fit)]
        + [(d, f1 + i, False, k, net[d]) for d in foreign_xray.DOMAINS for i in range(a.n_fit)],
        "eval": [(d, i, None, k, net[d]) for d in foreign_xray.DOMAINS for i in range(a.n_eval)]
        + [(d, 100_000 + i, False, k, net[d]) for d in foreign_xray.DOMAINS for i in range(a.n_eval_free)],
    }
    with ProcessPoolExecutor(a.jobs) as ex:
        for name, jobs in sets.items():
            rows = list(ex.map(_foreign, jobs, chunksize=4))
            own = range(10_000, 10_000 + a.n_own) if name == "fit" else range(9_000, 9_000 + a.n_own_eval)
            rows += list(ex.map(_own, [(s, k, own_net) for s in own], chunksize=4))
            name = name + ("_known" if k else "")
            (a.dir / f"{name}.json").write_text(json.dumps(rows))
            print(f"{name}: {len(rows)} frames, {sum(len(r['cands']) for r in rows)} candidates")


# --- fitting and judging --------------------------------------------------------------------


def _x(c: dict) -> np.ndarray:
    from autonav.perception.cascade import Shape, features

    sh = Shape(c["roundness"], c["elongation"], c["length_px"], c["extended"])
    return features(c["presence"], c["cnr"], c.get("size_ratio"), sh, c["radius_px"])


def fit_map(rows: list[dict], l2: float = 1e-2) -> np.ndarray:
    """Maximum-likelihood logistic coefficients (with a little ridge) on every candidate of ``rows``."""
    X = np.array([_x(c) for r in rows for c in r["cands"]])
    y = np.array([float(c["robot"]) for r in rows for c in r["cands"]])
    reg = np.r_[0.0, np.full(X.shape[1] - 1, l2)]

    def nll(w: np.ndarray) -> tuple[float, np.ndarray]:
        t = X @ w
        p = 1.0 / (1.0 + np.exp(-t))
        return float(np.sum(np.logaddexp(0.0, t) - y * t) + reg @ (w * w)), X.T @ (p - y) + 2 * reg * w

    return np.asarray(minimize(nll, np.zeros(X.shape[1]), jac=True, method="L-BFGS-B").x)


def winner(r: dict, w: np.ndarray) -> tuple[float, dict] | None:
    best = None
    for c in r["cands"]:
        t = float(w @ _x(c))
        p = 1.0 / (1.0 + math.exp(-t)) if t > -50 else 0.0
        if best is None or p > best[0]:
            best = (p, c)
    return best


def threshold(rows: list[dict], w: np.ndarray) -> float:
    """The least probability above the winner of every robot-free frame of ``rows`` (at least 0.5)."""
    top = [b[0] for r in rows if not r["kind"] for b in [winner(r, w)] if b]
    return max([0.5] + [min(1 - 1e-6, t + 1e-6) for t in top])


def judge(rows: list[dict], w: np.ndarray, thr: float) -> dict:
    out = {"visible": 0, "missed_bead": 0, "missed_helix": 0, "wrong_place": 0, "robot_free": 0, "false": 0}
    errs, scores = [], []
    for r in rows:
        b = winner(r, w)
        ok = b is not None and b[0] >= thr
        if b is not None:
            scores.append((b[0], bool(b[1]["robot"])))
        if not r["kind"]:
            out["robot_free"] += 1
            out["false"] += ok
            continue
        hit = ok and b[1]["robot"]
        out["wrong_place"] += ok and not hit
        if r["cnr"] >= 3.0:
            out["visible"] += 1
            if hit:
                errs.append(b[1]["error_px"])
            else:
                out[f"missed_{r['kind']}"] += 1
    e = np.array(errs) if errs else np.array([np.nan])
    out["err_median_px"] = float(np.nanmedian(e))
    out["err_p95_px"] = float(np.nanpercentile(e, 95))
    out["ece"], out["bins"] = ece(scores)
    return out


def ece(scores: list[tuple[float, bool]], n_bins: int = 10) -> tuple[float, list]:
    """Expected calibration error of (score, is the robot) pairs, equal-width bins; and the bins."""
    if not scores:
        return float("nan"), []
    s = np.array([p for p, _ in scores])
    y = np.array([float(t) for _, t in scores])
    idx = np.minimum((s * n_bins).astype(int), n_bins - 1)
    total, bins = 0.0, []
    for b in range(n_bins):
        m = idx == b
        if m.any():
            total += m.sum() / len(s) * abs(s[m].mean() - y[m].mean())
            bins.append([float(s[m].mean()), float(y[m].mean()), int(m.sum())])
    return float(total), bins


def lodo_table(fit_rows: list[dict], ev: list[dict]) -> dict:
    """Per chain: the map fitted without it (and its threshold) judged on its evaluation frames."""
    table = {}
    for d in foreign_xray.DOMAINS:
        train = [r for r in fit_rows if r["domain"] != d]
        w = fit_map(train)
        thr = threshold(train, w)
        table[d] = {**judge([r for r in ev if r["domain"] == d], w, thr), "threshold": thr}
    keys = ("visible", "missed_bead", "missed_helix", "wrong_place", "robot_free", "false")
    table["all chains"] = {k: sum(table[d][k] for d in foreign_xray.DOMAINS) for k in keys}
    return table


def print_table(title: str, table: dict) -> None:
    print(title)
    print(
        f"{'chain':20s} {'visible':>7s} {'missed':>6s} {'bead':>4s} {'helix':>5s} {'wrong':>5s} {'false':>9s} "
        f"{'med px':>6s} {'p95 px':>6s} {'ECE':>5s} {'thr':>5s}"
    )
    for d, t in table.items():
        tail = (
            f" {t['err_median_px']:6.2f} {t['err_p95_px']:6.2f} {t['ece']:5.3f} {t['threshold']:5.3f}"
            if "ece" in t
            else ""
        )
        print(
            f"{d:20s} {t['visible']:7d} {t['missed_bead'] + t['missed_helix']:6d} {t['missed_bead']:4d} "
            f"{t['missed_helix']:5d} {t['wrong_place']:5d} {t['false']:4d}/{t['robot_free']:<4d}" + tail
        )


def fit(a: argparse.Namespace) -> None:
    sets = {
        n: json.loads((a.dir / f"{n}.json").read_text())
        for n in ("fit", "fit_known", "eval", "eval_known")
        if (a.dir / f"{n}.json").is_file()
    }
    # The map is fitted on the second renderer's chains only: the simulator's camera is the
    # nets' own training camera, where their presence means something else (a clip or a
    # fiducial ball can get 1); it is judged apart with the map of every chain.
    fit_rows = [r for r in sets["fit"] + sets.get("fit_known", []) if r["domain"] != "own"]
    w_all = fit_map(fit_rows)
    thr_all = threshold(fit_rows, w_all)
    report = {}
    for name, hint in (("eval", "radius hint 8 px (size unknown)"), ("eval_known", "radius given (size known)")):
        if name not in sets:
            continue
        table = lodo_table(fit_rows, sets[name])
        own = [r for r in sets[name] if r["domain"] == "own"]
        table["own (all-chain fit)"] = {**judge(own, w_all, thr_all), "threshold": thr_all}
        print_table(f"# {hint}; each chain's map fitted on the other five", table)
        report[name] = table
    print("shipped map:", dict(zip(_names(), np.round(w_all, 3), strict=True)), "threshold", round(thr_all, 4))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    _diagram(report, a.out.with_suffix(".png"))
    a.out.with_suffix(".json").write_text(
        json.dumps({"tables": report, "coef": list(w_all), "threshold": thr_all}, indent=1)
    )
    if a.write:
        n_c = sum(len(r["cands"]) for r in fit_rows)
        a.write.write_text(
            json.dumps(
                {
                    "features": list(_names()),
                    "coef": [round(float(c), 5) for c in w_all],
                    "threshold": round(thr_all, 5),
                    # dump's --hint truth candidates are judged by the cascade with the size
                    # given, so their presences were measured zoomed (CascadeSettings.zoom_to_hint)
                    "zoom_to_hint": True,
                    "source": f"experiments/cascade_features.py fit --dir {a.dir}: {len(fit_rows)} frames of the six "
                    f"chains of foreign_xray.py (seeds {min(r['seed'] for r in fit_rows)}+, each judged by a net that "
                    f"never saw its chain where --models was given), radius hint 8 px and the robot's own, {n_c} candidates",
                },
                indent=1,
            )
        )


def _diagram(report: dict, path: Path) -> None:
    """Reliability of the winner's score per chain (each from the map fitted without that chain)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(report), figsize=(4.5 * len(report), 4.2), squeeze=False)
    for ax, (name, table) in zip(axes[0], report.items(), strict=True):
        ax.plot([0, 1], [0, 1], "k:", lw=1, label="perfect")
        for d in foreign_xray.DOMAINS:
            b = np.array(table[d]["bins"])
            if len(b):
                ax.plot(b[:, 0], b[:, 1], "o-", ms=3, lw=1, label=f"{d} (ECE {table[d]['ece']:.2f})")
        ax.set_xlabel("winner's score (probability it is the robot)")
        ax.set_ylabel("share of winners that are the robot")
        ax.set_title("size unknown" if name == "eval" else "size known")
        ax.legend(loc="upper left", fontsize=7)
    fig.suptitle("Cascade on chains left out of the net and of the map", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _names() -> tuple[str, ...]:
    from autonav.perception.cascade import FEATURES

    return FEATURES


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("--dir", type=Path, default=OUT)
    d.add_argument("--n-fit", type=int, default=50, help="fitting frames per chain (and as many robot-free)")
    d.add_argument("--n-eval", type=int, default=60, help="evaluation frames per chain")
    d.add_argument("--n-eval-free", type=int, default=100, help="robot-free evaluation frames per chain")
    d.add_argument("--n-own", type=int, default=300)
    d.add_argument("--n-own-eval", type=int, default=160)
    d.add_argument("--jobs", type=int, default=2)
    d.add_argument(
        "--models",
        type=Path,
        default=None,
        help="the leave-one-domain-out nets of detector_lodo.py: each chain judged by the net of its fold "
        "(the simulator's camera by the net of every chain); default: the packaged net",
    )
    d.add_argument(
        "--model",
        default=None,
        help="the net for every chain and the simulator's camera where --models is not given "
        "(a packaged name or an ONNX file; default: the packaged heatmap_v1)",
    )
    d.add_argument(
        "--hint", choices=["default", "truth"], default="default", help="radius hint: 8 px, or the robot's (known)"
    )
    f = sub.add_parser("fit")
    f.add_argument("--dir", type=Path, default=OUT)
    f.add_argument(
        "--out", type=Path, default=OUT / "lodo", help="the tables (.json) and the reliability diagram (.png)"
    )
    f.add_argument("--write", type=Path, default=None, help="write the all-chain fit here (the JSON beside a model)")
    a = ap.parse_args()
    dump(a) if a.cmd == "dump" else fit(a)


if __name__ == "__main__":
    main()
