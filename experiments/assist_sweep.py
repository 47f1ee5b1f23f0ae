"""Shared autonomy against teleoperation, simulated operators, many seeds (the shared-autonomy issue's figures).

Run: ``python experiments/assist_sweep.py [--seeds 20] [--first-seed 0] [--jobs 2] [--perception xray|truth]
[--parts forbidden] [--out DIR]``
(``--parts`` reruns only those parts and keeps the stored runs of the others, same settings).

Three parts, every run the same as ``autonav assist WORLD --operator sim ...`` (X-ray perception
by default, the operator's noise 0.6 of its command and 0.2 s lag unless given):

1. **assist vs teleop**: branch-v1 to END_B2 and END_B3 and maze-v1 to END, a goal-directed
   operator: success, time, lateral error from the route to the intended goal, side-wall
   contact, penetrations, operator effort, authority share; whether the goal was inferred
   before the last junction;
2. **forbidden branch**: branch-v1 with END_B2 forbidden and a pusher whose intention *is*
   END_B2 (the hardest case: it pushes into the closed branch all the way), teleop (no
   fixtures: it goes in) against assist; entries counted;
3. **wrong branch**: an operator who first heads for the other end and corrects (assist only):
   success and when the intended goal is inferred.

Writes experiments/out/assist/sweep.json (every run and the table) and assist_vs_teleop.png
(means and one standard deviation over seeds).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from autonav.assist.run import ASSIST_METRICS, AssistRunSettings, run_assist, sim_operator
from autonav.runner import RunSettings
from autonav.world import World, resolve_world

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plotting import figure, save, style  # noqa: E402

OUT_DEFAULT = Path("experiments/out/assist")
TARGETS = [("branch-v1", "END_B2"), ("branch-v1", "END_B3"), ("maze-v1", "END")]
_WORLDS: dict[str, World] = {}


def _one(job: tuple[str, str, str, str, int, str, str, float, float, float]) -> dict:
    part, wid, goal, mode, seed, kind, perception, noise, lag, max_time = job
    w = _WORLDS.get(wid) or _WORLDS.setdefault(wid, resolve_world(wid))
    forbid = (goal,) if part == "forbidden" else ()
    op = sim_operator(w, goal, kind, noise, lag, seed)
    s, _ = run_assist(
        w,
        AssistRunSettings(
            mode=mode,
            goal=goal,
            forbid=forbid,
            run=RunSettings(seed=seed, perception=perception, max_time_s=max_time),
        ),
        op,
    )
    row = {"part": part, "world": wid, "goal": goal, "mode": mode, "kind": kind, "seed": seed}
    row.update({k: s.get(k) for k in ASSIST_METRICS})
    return row


def _stat(rows: list[dict], key: str) -> tuple[float, float, int]:
    v = np.array([r[key] for r in rows if r[key] is not None], float)
    return (float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, len(v)) if len(v) else (np.nan, np.nan, 0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--perception", choices=["xray", "truth"], default="xray")
    ap.add_argument("--noise", type=float, default=0.6)
    ap.add_argument("--lag", type=float, default=0.2)
    ap.add_argument("--parts", default="compare,forbidden,wrong-branch")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1")
    ap.add_argument("--out", type=Path, default=OUT_DEFAULT, help="folder for sweep.json and the figure")
    a = ap.parse_args()
    out = a.out
    seeds = range(a.first_seed, a.first_seed + a.seeds)
    parts = [x.strip() for x in a.parts.split(",") if x.strip()]
    jobs = []
    for wid, goal in TARGETS:
        for mode in ("teleop", "assist"):
            jobs += [("compare", wid, goal, mode, s, "goal", a.perception, a.noise, a.lag, 120.0) for s in seeds]
    for mode in ("teleop", "assist"):
        # Held at the gate it never arrives: 45 s is long past the 20 s a run there takes.
        jobs += [
            ("forbidden", "branch-v1", "END_B2", mode, s, "pusher", a.perception, a.noise, a.lag, 45.0) for s in seeds
        ]
    jobs += [
        ("wrong-branch", "branch-v1", "END_B3", "assist", s, "wrong-branch", a.perception, a.noise, a.lag, 120.0)
        for s in seeds
    ]
    jobs = [j for j in jobs if j[0] in parts]
    kept: list[dict] = []
    if set(parts) != {"compare", "forbidden", "wrong-branch"} and (out / "sweep.json").is_file():
        old = json.loads((out / "sweep.json").read_text())
        same = {k: old["settings"].get(k) for k in ("seeds", "perception", "noise", "lag")}
        same["first_seed"] = old["settings"].get("first_seed", 0)
        if same != {
            "seeds": a.seeds,
            "first_seed": a.first_seed,
            "perception": a.perception,
            "noise": a.noise,
            "lag": a.lag,
        }:
            sys.exit(f"stored runs have other settings ({same}): rerun every part")
        kept = [r for r in old["runs"] if r["part"] not in parts]
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as ex:
            rows = kept + list(ex.map(_one, jobs))
    else:
        rows = kept + [_one(j) for j in jobs]

    table = []
    print(
        f"operator noise {a.noise}, lag {a.lag} s, perception {a.perception}, {a.seeds} seeds from {a.first_seed}; "
        "mean +- sd over seeds"
    )
    for part in ("compare", "forbidden", "wrong-branch"):
        groups: dict[tuple, list[dict]] = {}
        for r in rows:
            if r["part"] == part:
                groups.setdefault((r["world"], r["goal"], r["mode"], r["kind"]), []).append(r)
        print(f"\n[{part}]")
        for (wid, goal, mode, kind), rs in groups.items():
            ok = sum(bool(r["success"]) for r in rs)
            entry = {
                "part": part,
                "world": wid,
                "goal": goal,
                "mode": mode,
                "kind": kind,
                "runs": len(rs),
                "success": ok,
            }
            for key in (
                "time_to_goal_s",
                "lateral_error_rms_mm",
                "side_wall_contact_s",
                "operator_effort_mm",
                "authority_share",
            ):
                m, sd, n = _stat(rs, key)
                entry[key] = {"mean": round(m, 4), "sd": round(sd, 4), "n": n}
            entry["wall_penetrations"] = int(sum(r["wall_penetrations"] or 0 for r in rs))
            entry["forbidden_entries"] = int(sum(r["forbidden_entries"] or 0 for r in rs))
            entry["runs_entering_forbidden"] = int(sum(1 for r in rs if (r["forbidden_entries"] or 0) > 0))
            ib = [r["inferred_before_last_junction"] for r in rs if r["inferred_before_last_junction"] is not None]
            entry["inferred_before_last_junction"] = f"{sum(ib)}/{len(ib)}" if ib else None
            inferred = [r for r in rs if r["goal_inferred"] == goal]
            entry["goal_inferred_right"] = f"{len(inferred)}/{len(rs)}" if mode == "assist" else None
            table.append(entry)
            t, lat, side = entry["time_to_goal_s"], entry["lateral_error_rms_mm"], entry["side_wall_contact_s"]
            print(
                f"  {wid} -> {goal} {mode:<6} ({kind}): success {ok}/{len(rs)}, time {t['mean']:.1f} +- {t['sd']:.1f} s, "
                f"lateral rms {lat['mean']:.3f} +- {lat['sd']:.3f} mm, side-wall contact {side['mean']:.2f} +- {side['sd']:.2f} s, "
                f"penetrations {entry['wall_penetrations']}, forbidden entries {entry['forbidden_entries']} "
                f"(in {entry['runs_entering_forbidden']} runs), authority {entry['authority_share']['mean']:.2f}"
                + (
                    f", inferred before the last junction {entry['inferred_before_last_junction']}"
                    if mode == "assist"
                    else ""
                )
            )
    compare = [e for e in table if e["part"] == "compare"]
    for wid, goal in TARGETS:
        pair = {e["mode"]: e for e in compare if e["world"] == wid and e["goal"] == goal}
        if {"teleop", "assist"} <= set(pair):
            r_lat = pair["assist"]["lateral_error_rms_mm"]["mean"] / pair["teleop"]["lateral_error_rms_mm"]["mean"]
            r_t = pair["assist"]["time_to_goal_s"]["mean"] / pair["teleop"]["time_to_goal_s"]["mean"]
            print(f"  ratio assist/teleop {wid} -> {goal}: lateral error {r_lat:.2f}, time {r_t:.2f}")
    out.mkdir(parents=True, exist_ok=True)
    settings = {k: v for k, v in vars(a).items() if k not in ("parts", "out")}
    (out / "sweep.json").write_text(
        json.dumps({"settings": settings, "table": table, "runs": rows}, indent=1, default=str) + "\n"
    )
    _plot(compare, a, out)


def _plot(compare: list[dict], a: argparse.Namespace, out: Path) -> None:
    fig, axes = figure(3, 1, size=(15, 4.4))
    labels = [f"{w.replace('-v1', '')}\n{g}" for w, g in TARGETS]
    x = np.arange(len(TARGETS))
    for ax, (key, ylabel) in zip(
        axes,
        [
            ("time_to_goal_s", "time to goal (s)"),
            ("lateral_error_rms_mm", "lateral error from the route, RMS (mm)"),
            ("side_wall_contact_s", "side-wall contact (s)"),
        ],
        strict=True,
    ):
        for j, (mode, color) in enumerate((("teleop", "#888888"), ("assist", "#1f77b4"))):
            m, sd = [], []
            for wid, goal in TARGETS:
                e = next((e for e in compare if e["world"] == wid and e["goal"] == goal and e["mode"] == mode), None)
                m.append(e[key]["mean"] if e else np.nan)
                sd.append(e[key]["sd"] if e else np.nan)
            ax.bar(x + (j - 0.5) * 0.38, m, 0.36, yerr=sd, capsize=4, color=color, label=mode)
        ax.set_xticks(x, labels)
        style(ax, "world and goal", ylabel, legend=key == "side_wall_contact_s")
    save(
        fig,
        out / "assist_vs_teleop.png",
        f"Simulated operator (noise {a.noise}, lag {a.lag} s), {a.perception} perception: mean and sd over {a.seeds} seeds",
    )


if __name__ == "__main__":
    main()
