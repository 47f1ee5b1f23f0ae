"""Benchmark throughput: closed-loop episodes per minute (X-ray perception) on 1 and 2 Dask workers.

Run: ``python experiments/bench_throughput.py [--episodes 12] [--out DIR]``

One suite of X-ray closed-loop episodes (two small generated mazes, seeds 0..n/2-1, MPC) is
run twice through ``autonav bench``'s Dask path in one call: on a ``LocalCluster`` of one
worker, then of two (one thread each), each into a fresh results folder; the worlds are
generated beforehand so both runs do the same work. Printed: wall time, episodes per minute,
episodes per minute per core (worker), and the speed-up (wall 1 worker / wall 2 workers; the
goal is >= 1.8x on this 2-core machine). Wall times include the cluster's start-up and each
worker building a world's centerline once, as a user's run would.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

from autonav.bench.execute import ExecSettings, run_suite
from autonav.bench.families import ensure_world
from autonav.bench.suite import parse_suite

SUITE = """
name = "throughput"
timeout_s = 900
[[worlds]]
name = "maze"
family = "maze"
count = 2
params = {{ rows = 3, cols = 4, braid = 0.5, algorithm = "wilson" }}
[[tasks]]
kind = "loop"
controllers = ["mpc"]
perception = "xray"
seeds = {seeds}
max_time_s = 60.0
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=12, help="episodes per run (even)")
    ap.add_argument("--out", default=None, help="keep the results folders here (default: a temporary folder)")
    a = ap.parse_args()
    suite = parse_suite(SUITE.format(seeds=list(range(max(1, a.episodes // 2)))))
    root = Path(a.out or tempfile.mkdtemp(prefix="autonav-throughput-"))
    worlds = root / "worlds"
    for w in suite.worlds:
        ensure_world(worlds / w.key, w.family, w.params, w.seed, w.setup)
    results = {}
    for n in (1, 2):
        out = root / f"workers{n}"
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(worlds, out / "worlds")  # the same generated worlds for both runs
        t0 = time.perf_counter()
        res = run_suite(suite, out, ExecSettings(executor="dask", workers=n))
        wall = time.perf_counter() - t0
        if res.failed or res.done != res.runs:
            raise SystemExit(f"{n} worker(s): {res.failed} runs failed, {res.done}/{res.runs} done")
        per_min = 60.0 * res.runs / wall
        results[n] = {
            "episodes": res.runs,
            "wall_s": round(wall, 2),
            "episodes_per_min": round(per_min, 3),
            "episodes_per_min_per_core": round(per_min / n, 3),
        }
        print(
            f"{n} worker(s): {res.runs} episodes in {wall:6.1f} s = {per_min:5.2f} episodes/min "
            f"= {per_min / n:5.2f} per core per min",
            flush=True,
        )
    speedup = results[1]["wall_s"] / results[2]["wall_s"]
    print(f"speed-up 1 -> 2 workers: {speedup:.2f}x (goal >= 1.8x)")
    print(json.dumps({"workers": results, "speedup": round(speedup, 3), "out": str(root)}))


if __name__ == "__main__":
    main()
