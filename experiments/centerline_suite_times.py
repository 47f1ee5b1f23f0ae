"""Seconds per lumen (load + centerline) over a benchmark suite, in one process, and a comparison.

Run one process per checkout, each pinned to its own core, at the same time (the machine is
shared and noisy; only figures from one run side by side are compared)::

    git worktree add /tmp/old REV
    PYTHONPATH=/tmp/old taskset -c 0 python experiments/centerline_suite_times.py time standard old.csv &
    taskset -c 1 python experiments/centerline_suite_times.py time standard new.csv; wait
    python experiments/centerline_suite_times.py compare old.csv new.csv

``time`` generates the suite's worlds once under ``--worlds`` (default
``~/.cache/autonav/suite-worlds``) and writes one row per lumen: faces, load and centerline
seconds, pitch, ends and junctions found. ``compare`` prints, per family, the summed seconds of
both, their ratio, and the lumens of up to 50k faces over 2 s (the issue's goal), and the lumens
whose end or junction count differs between the two.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path


def _time(suite_name: str, out: Path, worlds: Path, limit: int | None = None) -> None:
    from autonav.bench.families import ensure_world
    from autonav.bench.suite import load_suite
    from autonav.planning.centerline import extract_centerline
    from autonav.world import load_world

    suite = load_suite(suite_name)
    seen: set[str] = set()
    with out.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["world_id", "family", "faces", "load_s", "cl_s", "pitch", "ends", "junc"])
        for spec in suite.worlds:
            if spec.key in seen:
                continue
            if limit is not None and len(seen) >= limit:
                break
            seen.add(spec.key)
            folder = worlds / spec.key
            ensure_world(folder, spec.family, spec.params, spec.seed, spec.setup)
            t0 = time.perf_counter()
            world = load_world(folder / "world.toml")
            t1 = time.perf_counter()
            cl = extract_centerline(world.lumen)
            t2 = time.perf_counter()
            w.writerow(
                [
                    spec.key,
                    spec.family,
                    len(world.lumen.mesh.faces),
                    f"{t1 - t0:.3f}",
                    f"{t2 - t1:.3f}",
                    f"{cl.pitch_mm:.4f}",
                    len(cl.endpoints),
                    len(cl.junctions),
                ]
            )
            fh.flush()


def _compare(old: Path, new: Path, goal_s: float = 2.0, max_faces: int = 50_000) -> None:
    def rows(p: Path) -> dict[str, dict[str, str]]:
        with p.open(encoding="utf-8") as fh:
            return {r["world_id"]: r for r in csv.DictReader(fh)}

    a, b = rows(old), rows(new)
    keys = [k for k in a if k in b]

    def sec(r: dict[str, str]) -> float:
        return float(r["load_s"]) + float(r["cl_s"])

    fams: dict[str, list[float]] = {}
    changed = []
    for k in keys:
        f = fams.setdefault(a[k]["family"], [0, 0.0, 0.0, 0, 0])
        small = int(a[k]["faces"]) <= max_faces
        f[0] += 1
        f[1] += sec(a[k])
        f[2] += sec(b[k])
        f[3] += small and sec(a[k]) > goal_s
        f[4] += small and sec(b[k]) > goal_s
        if (a[k]["ends"], a[k]["junc"]) != (b[k]["ends"], b[k]["junc"]):
            changed.append(k)
    print(
        f"{'family':8s} {'lumens':>6s} {'old s':>8s} {'new s':>8s} {'new/old':>7s}  over {goal_s:g} s (<= {max_faces} faces): old, new"
    )
    tot = [0, 0.0, 0.0, 0, 0]
    for name, f in sorted(fams.items()):
        print(f"{name:8s} {f[0]:6d} {f[1]:8.1f} {f[2]:8.1f} {f[2] / f[1]:7.2f}  {f[3]:3d} {f[4]:3d}")
        tot = [t + x for t, x in zip(tot, f, strict=True)]
    print(f"{'all':8s} {tot[0]:6d} {tot[1]:8.1f} {tot[2]:8.1f} {tot[2] / tot[1]:7.2f}  {tot[3]:3d} {tot[4]:3d}")
    srt = sorted(keys, key=lambda k: sec(b[k]))
    med = srt[len(srt) // 2]
    print(
        f"median new {sec(b[med]):.2f} s; slowest new: "
        + ", ".join(f"{k} {sec(b[k]):.2f} s (old {sec(a[k]):.2f})" for k in srt[-4:])
    )
    print(f"end or junction counts that differ: {len(changed)}" + (f" ({', '.join(changed)})" if changed else ""))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("time")
    t.add_argument("suite")
    t.add_argument("out", type=Path)
    t.add_argument("--worlds", type=Path, default=Path.home() / ".cache" / "autonav" / "suite-worlds")
    t.add_argument("--limit", type=int, default=None, help="only the first N lumens (a trial run)")
    c = sub.add_parser("compare")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    args = ap.parse_args()
    if args.cmd == "time":
        _time(args.suite, args.out, args.worlds, args.limit)
    else:
        _compare(args.old, args.new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
