"""The cascade's acceptance rule and presence calibration, chosen on the project's own camera.

This is the tuning split of issue 15: full frames from the simulator's camera
(:class:`autonav.sim.xray.XRayCamera`) on the built-in worlds, with beads and helices of drawn
size, contrast and dose, the magnet in the beam in a third of them, surgical clips as clutter
in a third, a quarter robot-free; seeds 9000+ (the training crops used 1000-8999). The foreign
renderer (``experiments/foreign_xray.py``) is never used here: it is the held-out check.

Every candidate the cascade weighs is recorded with its evidence (the net's presence, the CNR
measured in the frame) and whether it is the robot (within max(3 px, its radius) of the
truth). Printed: for each rule "net presence >= 0.8 and CNR >= c_net, or CNR >= 4 and presence
>= 0.05", the share of robots found (by CNR bin of the robot itself) and false detections per
1,000 robot-free frames; and the reliability of the winner's score (expected calibration
error, 10 bins) with the diagram as a figure.

    python experiments/cascade_own.py --n 400 --jobs 2                # radius hint 8 px, as a user
    python experiments/cascade_own.py --n 400 --jobs 2 --hint truth   # the robot's true radius
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_perception import inside_points, magnet_beside  # noqa: E402

WORLDS = ("branch-v1", "straight-v1", "maze-v1")
SEED0 = 9000
OUT = Path("experiments/out/perception")
C_NET = (0.0, 1.0, 1.5, 2.0, 2.5, 3.0)


def own_frame(seed: int) -> tuple[np.ndarray, np.ndarray | None, str, float]:
    """One frame of the tuning split: (image, the robot's true centre px or None, kind, radius px)."""
    from autonav.sim.xray import XRayCamera, XRaySettings
    from autonav.world import resolve_world

    rng = np.random.default_rng(seed)
    base = resolve_world(WORLDS[seed % len(WORLDS)])
    px_mm = base.imaging.pixel_size_mm
    kind = "bead" if rng.random() < 0.45 else "helix"
    d_px = rng.uniform(8.0, 28.0) if kind == "bead" else rng.uniform(4.0, 14.0)
    for _ in range(8):  # a robot that fits the world's lumen: smaller until it does
        d_mm = d_px * px_mm
        if kind == "bead":
            robot = dataclasses.replace(base.robot, kind="bead", diameter_mm=d_mm, length_mm=d_mm)
        else:
            robot = dataclasses.replace(
                base.robot,
                kind="helix",
                diameter_mm=d_mm,
                length_mm=min(rng.uniform(2.5, 5.5) * d_mm, 45.0 * px_mm),
                pitch_mm=rng.uniform(0.7, 1.3) * d_mm,
            )
        pts = inside_points(dataclasses.replace(base, robot=robot), rng, 3)
        if len(pts) >= 2:
            break
        d_px *= 0.8
    else:
        raise RuntimeError(f"seed {seed}: no place for the robot in {base.id}")
    world = dataclasses.replace(base, robot=robot)
    settings = XRaySettings(
        dose_photons_per_px=float(math.exp(rng.uniform(math.log(100), math.log(3000)))),
        robot_mu_per_mm=None if kind == "bead" else float(rng.uniform(0.2, 0.7)),
        blur_sigma_px=float(rng.uniform(0.5, 1.0)),
        vignetting=float(rng.uniform(0.1, 0.35)),
        display_gamma=float(rng.uniform(0.5, 0.9)),
        mode="ds" if rng.random() < 0.3 else "cine",
        pps=30.0,
    )
    cam = XRayCamera(world, settings, seed=seed)
    cam.render(0.0, 0, pts[0], np.array([1.0, 0.0, 0.0]))  # the DS mask, robot elsewhere
    empty = rng.random() < 0.25
    th = rng.uniform(0, 2 * math.pi)
    el = rng.uniform(-math.radians(30), math.radians(30))
    heading = np.array([math.cos(th) * math.cos(el), math.sin(th) * math.cos(el), math.sin(el)])
    magnet = magnet_beside(world, pts[1], rng) if rng.random() < 1 / 3 else None
    clutter = pts[2:, :2] if (len(pts) > 2 and rng.random() < 1 / 3) else None
    fr = cam.render(1 / 30.0, 1, None if empty else pts[1], heading, magnet, clutter)
    return fr.image, None if empty else fr.truth_center_px, kind, 0.5 * d_px


def _frame(job: tuple[int, str, str | None] | tuple[int, str, str | None, float]) -> dict:
    from autonav.perception.cascade import CascadeDetector, CascadeSettings, measure_cnr
    from autonav.perception.learned import resolve_model

    seed, hint, model = job[:3]
    proposal_scale = job[3] if len(job) > 3 else 1.0
    image, truth, kind, radius_px = own_frame(seed)
    empty = truth is None
    model_path = None if model is None else resolve_model(model)
    det = CascadeDetector(
        # No calibration: every candidate is kept by the fixed rule's order and re-weighed below.
        CascadeSettings(
            radius_px=8.0 if hint == "default" else radius_px,
            radius_known=hint != "default",
            cnr_min=0.0,
            model_path=model_path,
            calibration=None,
            proposal_scale=proposal_scale,
        )
    )
    t0 = time.perf_counter()
    out = det(image)
    ms = (time.perf_counter() - t0) * 1e3
    cnr = None if truth is None else measure_cnr(image, float(truth[0]), float(truth[1]), radius_px)
    cands = []
    for c in out.candidates:
        robot_here = truth is not None and float(np.linalg.norm(c.center_px - truth)) <= max(3.0, radius_px)
        err = None if truth is None else float(np.linalg.norm(c.center_px - truth))
        hint_px = 8.0 if hint == "default" else radius_px
        cands.append(
            {
                "presence": c.presence,
                "cnr": c.cnr,
                "size_ratio": None if hint == "default" else c.radius_px / hint_px,
                "robot": robot_here,
                "error_px": err,
                "radius_px": c.radius_px,
                "roundness": c.roundness,
                "elongation": c.elongation,
                "length_px": c.length_px,
                "extended": c.extended,
            }
        )
    return {"seed": seed, "kind": None if empty else kind, "radius_px": radius_px, "cnr": cnr, "ms": ms, "cands": cands}


def decide(cands: list[dict], c_net: float, p_thr: float = 0.8, floor: float = 0.05, c_acc: float = 4.0) -> dict | None:
    """The winner under a rule (CascadeDetector's own, plus a least CNR ``c_net`` for the net's acceptance)."""
    from autonav.perception.cascade import CascadeSettings, accepts, robot_score

    s = CascadeSettings(presence_threshold=p_thr, presence_floor=floor, cnr_accept=c_acc, cnr_min=0.0)
    acc = [
        c
        for c in cands
        if accepts(c["presence"], c["cnr"], s) and (c["presence"] < p_thr or c["cnr"] >= c_net or c["cnr"] >= c_acc)
    ]
    if not acc:
        return None
    return max(acc, key=lambda c: robot_score(c["presence"], c["cnr"]))


def calibrated(rows: list[dict], bins: dict, model: str | None) -> tuple[str, dict]:
    """The line and entry of the cascade's own decision under the calibration beside its model."""
    from autonav.perception.cascade import calibration_beside
    from autonav.perception.learned import resolve_model

    cal = calibration_beside(resolve_model(model or "heatmap_v1"))
    if cal is None:
        return "", {}

    def winner(r: dict) -> dict | None:
        acc = [c for c in r["cands"] if cal.probability(c["presence"], c["cnr"], c["size_ratio"]) >= cal.threshold]
        return max(acc, key=lambda c: cal.probability(c["presence"], c["cnr"], c["size_ratio"])) if acc else None

    line, entry = "calibrated  ", {}
    for name, f in bins.items():
        sel = [r for r in rows if r["kind"] and f(r["cnr"])]
        hit = sum(1 for r in sel if (w := winner(r)) is not None and w["robot"])
        line += f"{hit:>6}/{len(sel):<4} {hit / max(1, len(sel)):4.2f} "
        entry[name] = [hit, len(sel)]
    free = [r for r in rows if r["kind"] is None]
    wrong = sum(1 for r in rows if r["kind"] and (w := winner(r)) is not None and not w["robot"])
    fp = sum(1 for r in free if winner(r) is not None)
    line += f"  {wrong:5d}  {1000 * fp / max(1, len(free)):5.0f}"
    entry.update(wrong=wrong, false_detections=fp, robot_free=len(free))
    conf, correct = [], []
    for r in rows:
        if r["cands"]:
            w = max(r["cands"], key=lambda c: cal.probability(c["presence"], c["cnr"], c["size_ratio"]))
            conf.append(cal.probability(w["presence"], w["cnr"], w["size_ratio"]))
            correct.append(bool(w["robot"]))
    e, pts = ece(np.array(conf), np.array(correct, float))
    entry.update(ece=e, reliability=pts)
    return line + f"   (winner's probability: ECE {e:.3f})", entry


def ece(conf: np.ndarray, correct: np.ndarray, bins: int = 10) -> tuple[float, list[tuple[float, float, int]]]:
    """Expected calibration error and the diagram's points (mean confidence, accuracy, count)."""
    edges = np.linspace(0, 1, bins + 1)
    pts, e = [], 0.0
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (conf >= lo) & ((conf < hi) | (hi == 1.0))
        if m.sum():
            pts.append((float(conf[m].mean()), float(correct[m].mean()), int(m.sum())))
            e += m.sum() / len(conf) * abs(conf[m].mean() - correct[m].mean())
    return float(e), pts


def main() -> None:
    from autonav.perception.cascade import robot_score

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=400)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--hint", choices=["default", "truth"], default="default", help="radius hint: 8 px or the truth")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--model", default=None, help="the net: a packaged model's name or an ONNX file (default heatmap_v1)"
    )
    ap.add_argument("--proposal-scale", type=float, default=1.0, help="CascadeSettings.proposal_scale")
    a = ap.parse_args()
    t0 = time.time()
    with ProcessPoolExecutor(a.jobs) as ex:
        rows = list(
            ex.map(_frame, [(s, a.hint, a.model, a.proposal_scale) for s in range(SEED0, SEED0 + a.n)], chunksize=4)
        )
    out = a.out or OUT / (
        f"cascade_own_{a.hint}.json" if a.model is None else f"cascade_own_{a.hint}_{Path(a.model).stem}.json"
    )
    free = [r for r in rows if r["kind"] is None]
    bins = {"cnr>=3": lambda x: x >= 3, "1<=cnr<3": lambda x: 1 <= x < 3, "cnr<1": lambda x: x < 1}
    print(
        f"# own camera (tuning split), {a.n} frames, {len(free)} robot-free, radius hint {a.hint}; {time.time() - t0:.0f} s"
    )
    print("rule c_net  " + "  ".join(f"{k:>14}" for k in bins) + "   wrong  FP/1k")
    table = {}
    for c_net in C_NET:
        line, entry = f"      {c_net:4.1f}  ", {}
        for name, f in bins.items():
            sel = [r for r in rows if r["kind"] and f(r["cnr"])]
            hit = sum(1 for r in sel if (w := decide(r["cands"], c_net)) is not None and w["robot"])
            line += f"{hit:>6}/{len(sel):<4} {hit / max(1, len(sel)):4.2f} "
            entry[name] = [hit, len(sel)]
        wrong = sum(1 for r in rows if r["kind"] and (w := decide(r["cands"], c_net)) is not None and not w["robot"])
        fp = sum(1 for r in free if decide(r["cands"], c_net) is not None)
        line += f"  {wrong:5d}  {1000 * fp / max(1, len(free)):5.0f}"
        entry.update(wrong=wrong, false_detections=fp, robot_free=len(free))
        table[str(c_net)] = entry
        print(line)
    line, entry = calibrated(rows, bins, a.model)
    if line:  # the detector's own decision (the rules above re-weigh its candidates' evidence)
        table["calibrated"] = entry
        print(line)
    # Reliability of the winner's score as "this is the robot" (robot-free frames: a winner is wrong).
    conf, correct = [], []
    for r in rows:
        if r["cands"]:
            w = max(r["cands"], key=lambda c: robot_score(c["presence"], c["cnr"]))
            conf.append(robot_score(w["presence"], w["cnr"]))
            correct.append(bool(w["robot"]))
    e, pts = ece(np.array(conf), np.array(correct, float))
    print(
        f"winner score: ECE {e:.3f} over {len(conf)} frames; diagram (confidence, accuracy, n): "
        + ", ".join(f"({c:.2f}, {acc:.2f}, {k})" for c, acc, k in pts)
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps({"n": a.n, "hint": a.hint, "rules": table, "ece": e, "reliability": pts, "rows": rows}, indent=1)
    )


if __name__ == "__main__":
    main()
