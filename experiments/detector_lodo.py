"""Leave-one-domain-out training and evaluation of the learned detector (issue 15).

The second renderer's six acquisition chains (``experiments/foreign_xray.py``) are split into
three folds of related chains. For each fold a net is fine-tuned from the packaged model on the
project's own crops (``detector_data.py``) and the crops of the *other* folds' chains
(``detector_data_foreign.py``, training seeds), then run through ``autonav detect``'s path on
frames of its own fold's chains (evaluation seeds): a chain it never saw. The model shipped is
trained on every chain the same way; its figures on the chains are not held out and are not
reported as such.

    pip install -e ".[train]"
    python experiments/detector_data.py --n 24000 --seed 1000 --out $D/crops.npz
    for d in clinical grid lag highbit webcam phantom; do
        python experiments/detector_data_foreign.py --domains $d --n 800 --out $D/crops_foreign_$d.npz
    done
    python experiments/detector_lodo.py train --data-dir $D          # 3 folds + the shipped net
    python experiments/detector_lodo.py eval --data-dir $D --n 60    # per-domain table

``$D`` is ``experiments/out/detector`` by default; the crops stay out of git (tens of MB).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import foreign_xray  # noqa: E402

FOLDS: dict[str, tuple[str, ...]] = {
    "xray": ("clinical", "grid", "lag"),  # log display of an image intensifier / flat panel
    "raw-webcam": ("highbit", "webcam"),  # raw counts, and a photographed monitor
    "phantom": ("phantom",),  # acrylic block in air, occluders, no anatomy
}
OWN_SHARE = 0.4  # of each batch: the project's own crops (the closed loop's camera stays learned)
HERE = Path(__file__).resolve().parent


def train_args(
    data_dir: Path,
    held_out: tuple[str, ...],
    out: Path,
    iters: int,
    threads: int,
    init: Path,
    helix_share: float = 0.0,
) -> list[str]:
    train = [d for d in foreign_xray.DOMAINS if d not in held_out]
    files = [data_dir / "crops.npz"] + [data_dir / f"crops_foreign_{d}.npz" for d in train]
    rest = 1 - OWN_SHARE - helix_share
    mix = [OWN_SHARE] + [rest / len(train)] * len(train)
    if helix_share > 0:  # the --helix-only crops of the same chains
        files += [data_dir / f"crops_foreign_helix_{d}.npz" for d in train]
        mix += [helix_share / len(train)] * len(train)
    return [
        sys.executable,
        str(HERE / "train_detector.py"),
        "--init",
        str(init),
        "--data",
        *map(str, files),
        "--mix",
        *(f"{m:.4f}" for m in mix),
        "--iters",
        str(iters),
        "--lr",
        "1e-3",
        "--seed",
        "15",
        "--threads",
        str(threads),
        "--out",
        str(out),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("stage", choices=["train", "eval"])
    ap.add_argument("--data-dir", type=Path, default=Path("experiments/out/detector"))
    ap.add_argument("--models", type=Path, default=Path("experiments/out/detector/lodo"))
    ap.add_argument("--iters", type=int, default=1500)
    ap.add_argument(
        "--init",
        default=str(HERE.parent / "autonav" / "models" / "heatmap_v1.onnx"),
        help="train: the net to start from; {fold} stands for the fold's name (to go on from earlier fold nets)",
    )
    ap.add_argument(
        "--helix-share", type=float, default=0.0, help="train: share of each batch from the --helix-only crops"
    )
    ap.add_argument("--jobs", type=int, default=2, help="trainings (or frames) at once, one thread each")
    ap.add_argument("--n", type=int, default=60, help="evaluation frames per domain")
    ap.add_argument("--seed", type=int, default=0, help="eval: the first evaluation seed")
    ap.add_argument("--robot-free", action="store_true", help="eval: frames without a robot only")
    ap.add_argument("--folds", default=",".join(FOLDS) + ",all")
    ap.add_argument(
        "--calibration",
        type=Path,
        default=None,
        help="eval: the cascade's calibration (detector_calibrate.py) put beside each fold's net; "
        "without it the cascade uses its fixed rule",
    )
    a = ap.parse_args()
    folds = a.folds.split(",")
    a.models.mkdir(parents=True, exist_ok=True)
    if a.stage == "train":
        cmds = []
        for f in folds:
            held = FOLDS.get(f, ())
            out = a.models / f"heatmap_lodo_{f}.onnx"
            init = Path(a.init.format(fold=f))
            cmds.append((f, train_args(a.data_dir, held, out, a.iters, 1, init, a.helix_share)))

        def run(job: tuple[str, list[str]]) -> int:
            f, cmd = job
            with open(a.models / f"train_{f}.log", "w") as log:
                return subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, check=False).returncode

        with ThreadPoolExecutor(a.jobs) as ex:
            codes = list(ex.map(run, cmds))
        for (f, _), rc in zip(cmds, codes, strict=True):
            print(f"{f}: exit {rc} ({a.models / f'train_{f}.log'})")
        return
    rows = []
    for f in folds:
        if f not in FOLDS:
            continue
        beside = a.models / f"heatmap_lodo_{f}.cascade.json"
        beside.unlink(missing_ok=True)
        if a.calibration is not None:
            shutil.copyfile(a.calibration, beside)
        out = a.models / (f"domains_{f}_robot_free.json" if a.robot_free else f"domains_{f}.json")
        cmd = [
            sys.executable,
            str(HERE / "bench_detector_domains.py"),
            "--n",
            str(a.n),
            "--jobs",
            str(a.jobs),
            "--domains",
            ",".join(FOLDS[f]),
            "--detectors",
            "cascade,learned",
            "--model",
            str(a.models / f"heatmap_lodo_{f}.onnx"),
            "--out",
            str(out),
            "--seed",
            str(a.seed),
        ] + (["--robot-free"] if a.robot_free else [])
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        for t in json.loads(out.read_text())["summary"]:
            if t["domain"] != "all":
                rows.append({"fold": f, **t})
    rule = f"calibration {a.calibration}" if a.calibration else "the cascade's fixed rule"
    print(f"# leave-one-domain-out: each chain judged by the net that never saw it; {a.n} frames per domain; {rule}")
    print(
        f"{'domain':9s} {'fold':10s} {'detector':9s} {'visible':>7s} {'missed':>6s} {'med px':>6s} "
        f"{'p95 px':>6s} {'wrong':>5s} {'free':>4s} {'FP/1k':>6s} {'p50 ms':>6s}"
    )
    for t in rows:
        print(
            f"{t['domain']:9s} {t['fold']:10s} {t['detector']:9s} {t['visible']:7d} {t['visible_missed']:6d} "
            f"{t['err_median_px']:6.2f} {t['err_p95_px']:6.2f} {t['wrong_place']:5d} {t['robot_free']:4d} "
            f"{t['false_per_1000']:6.0f} {t['ms_p50']:6.1f}"
        )
    (a.models / ("lodo_summary_robot_free.json" if a.robot_free else "lodo_summary.json")).write_text(
        json.dumps(rows, indent=1)
    )


if __name__ == "__main__":
    main()
