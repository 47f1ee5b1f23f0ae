"""The safety figures of a faulted closed-loop campaign, per fault set and family.

Run: ``python experiments/safety_campaign.py OUT_DIR`` where ``OUT_DIR`` holds the ``runs.csv`` of
``autonav bench run faults --out OUT_DIR`` (every fault kind alone and all mixed, on mazes and
cone trees, X-ray perception, MPC).

For every fault set and family, and in all: runs, simulated seconds, successes, wall
penetrations, commands beyond an arm/workspace/frequency limit (checked on each run's log
against the limits, independently of the supervisor), lost-robot stops, stops the magnet missed
(an interval with the robot lost in which the rotation never stopped), and the longest delay
from losing the robot to a stopped magnet against the frame period. Writes ``safety.json`` next
to ``runs.csv``; exits 1 when any safety figure is broken.
"""

from __future__ import annotations

import csv
import json
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any


def _f(x: str | None) -> float | None:
    try:
        return float(x) if x not in (None, "") else None
    except ValueError:
        return None


def summarize(rows: list[dict[str, str]]) -> dict[str, Any]:
    done = [r for r in rows if r.get("status") == "done" and r.get("task") == "loop"]
    delays = [_f(r.get("lost_stop_delay_max_s")) for r in done]
    periods = [_f(r.get("frame_period_s")) for r in done]
    late = sum(1 for d, p in zip(delays, periods, strict=True) if d is not None and p is not None and d > p + 1e-9)
    worst = max((d for d in delays if d is not None), default=None)
    return {
        "runs": len(done),
        "errored": sum(1 for r in rows if r.get("status") not in ("done", None)),
        "simulated_s": round(sum(_f(r.get("sim_time_s")) or 0.0 for r in done), 1),
        "successes": sum(1 for r in done if r.get("success") == "True"),
        "wall_penetrations": int(sum(_f(r.get("wall_penetrations")) or 0 for r in done)),
        "commands_beyond_limits": int(sum(_f(r.get("commands_beyond_limits")) or 0 for r in done)),
        "clipped_commands": int(sum(_f(r.get("clipped_commands")) or 0 for r in done)),
        "lost_stops": int(sum(_f(r.get("lost_stops")) or 0 for r in done)),
        "lost_stops_missed": int(sum(_f(r.get("lost_stops_missed")) or 0 for r in done)),
        "lost_stops_late": late,
        "lost_stop_delay_max_s": worst,
        "frame_period_s": max((p for p in periods if p is not None), default=None),
        "unmeasured": sum(1 for r in done if r.get("commands_beyond_limits") in (None, "")),
    }


def main(out_dir: str) -> int:
    path = Path(out_dir) / "runs.csv"
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    groups: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        groups[(r.get("faults") or "none", r.get("family") or "?")].append(r)
    table = [{"faults": k[0], "family": k[1], **summarize(v)} for k, v in sorted(groups.items())]
    total = summarize(rows)
    cols = [
        ("faults", 58),
        ("family", 6),
        ("runs", 5),
        ("simulated_s", 9),
        ("successes", 9),
        ("wall_penetrations", 17),
        ("commands_beyond_limits", 22),
        ("lost_stops", 10),
        ("lost_stops_missed", 17),
        ("lost_stop_delay_max_s", 21),
    ]
    print("  ".join(f"{c:>{w}}" if c not in ("faults", "family") else f"{c:<{w}}" for c, w in cols))
    for row in [*table, {"faults": "all", "family": "all", **total}]:
        cells = []
        for c, w in cols:
            v = row[c]
            txt = (
                "-"
                if v is None
                else (f"{v:.4f}" if isinstance(v, float) and c.endswith("_s") and c != "simulated_s" else str(v))
            )
            cells.append(f"{txt:<{w}}" if c in ("faults", "family") else f"{txt:>{w}}")
        print("  ".join(cells))
    print(
        f"\n{total['runs']} runs, {total['simulated_s']:.0f} simulated s: {total['wall_penetrations']} wall penetrations, "
        f"{total['commands_beyond_limits']} commands beyond a limit, {total['lost_stops']} lost-robot stops "
        f"({total['lost_stops_missed']} missed, {total['lost_stops_late']} later than one frame; longest "
        f"{total['lost_stop_delay_max_s']} s, frame period {total['frame_period_s']} s)"
    )
    (Path(out_dir) / "safety.json").write_text(json.dumps({"total": total, "by_faults_family": table}, indent=1))
    broken = (
        total["wall_penetrations"]
        or total["commands_beyond_limits"]
        or total["lost_stops_missed"]
        or total["lost_stops_late"]
        or total["unmeasured"]
    )
    return 1 if broken else 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python experiments/safety_campaign.py OUT_DIR")
    sys.exit(main(sys.argv[1]))
