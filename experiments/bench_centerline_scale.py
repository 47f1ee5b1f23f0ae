"""Centerline extraction time and memory against faces, length and volume, on one core.

Run: ``python experiments/bench_centerline_scale.py [--out experiments/out/centerline_scale]
[--baseline CHECKOUT] [--repeat N]``

Each case runs in a fresh process (its peak RSS is its own; ``OMP_NUM_THREADS=1``). With
``--baseline`` (another checkout of the repository, e.g. ``git worktree add /tmp/old REV``) each
case runs alternately with that checkout's ``autonav`` and with this one, ``--repeat`` times each,
the least time kept: the ratio is measured side by side on a shared machine. Families:

- **tube**: generated tortuous 3-D tubes 80-600 mm long; the 120 mm one also subdivided to
  ~200k faces (same lumen, 4x and 16x the faces);
- **tree**: a generated 3-D Murray tree of depth 4, and subdivided to ~200k faces;
- **blob**: closed spheres of 10 mm radius with 10k-200k faces, and an aneurysm-like chamber;
- **box**: boxes 1 m and 10 m long (the voxel caps, not the 1 mm ceiling, set the pitch).

Prints a table (faces, length of the centerline, volume, pitch, seconds, peak MB, topology) and
writes ``scale.csv`` and ``scale.json``. The goals it is read against: <= 2 s and <= 1 GB up to
50k faces; <= 10 s and <= 2 GB for any 200k-face lumen.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import trimesh


def _case_mesh(kind: str, arg: float) -> trimesh.Trimesh:
    from autonav.worldgen.tree import MurrayParams, generate_murray
    from autonav.worldgen.tube import TubeParams, generate_tube

    if kind == "tube":
        m = generate_tube(TubeParams(length_mm=float(arg)), seed=3).spec.lumen
    elif kind == "tube-sub":
        m = generate_tube(TubeParams(length_mm=120.0), seed=3).spec.lumen
        for _ in range(int(arg)):
            m = trimesh.Trimesh(*trimesh.remesh.subdivide(m.vertices, m.faces), process=False)
    elif kind == "tree":
        m = generate_murray(MurrayParams(depth=4, three_d=True), seed=5).spec.lumen
        for _ in range(int(arg)):
            m = trimesh.Trimesh(*trimesh.remesh.subdivide(m.vertices, m.faces), process=False)
    elif kind == "blob":
        n = int(np.sqrt(arg / 2))
        m = trimesh.creation.uv_sphere(10.0, count=[n, n])
    elif kind == "chamber":
        # A 40 mm chamber with an inlet and an outlet tube: an aneurysm-like blob on a vessel.
        import manifold3d as mf

        a = mf.Manifold.sphere(20.0, 256)
        t = mf.Manifold.cylinder(120.0, 3.0, 3.0, 96).rotate((0.0, 90.0, 0.0)).translate((-60.0, 0.0, 0.0))
        g = (a + t).to_mesh64()
        m = trimesh.Trimesh(np.asarray(g.vert_properties)[:, :3], np.asarray(g.tri_verts), process=False)
    elif kind == "box":
        m = trimesh.creation.box([float(arg), 200.0, 200.0])
    else:
        raise ValueError(kind)
    if m is None:
        raise RuntimeError(f"{kind}: the generator made no lumen")
    return m


def _run(kind: str, arg: float) -> dict[str, Any]:
    os.environ["OMP_NUM_THREADS"] = "1"
    from autonav.geometry import prepare_lumen
    from autonav.planning.centerline import extract_centerline

    mesh = _case_mesh(kind, arg)
    t0 = time.perf_counter()
    lumen = prepare_lumen(mesh, f"{kind}-{arg}")
    t_load = time.perf_counter() - t0
    cl = extract_centerline(lumen)
    total = time.perf_counter() - t0
    length = sum(float(d["length_mm"]) for _, _, d in cl.graph.edges(data=True))
    return {
        "case": f"{kind}-{arg:g}",
        "family": kind.split("-")[0],
        "faces": len(mesh.faces),
        "volume_mm3": round(float(lumen.mesh.volume), 1),
        "centerline_mm": round(length, 1),
        "pitch_mm": round(cl.pitch_mm, 4),
        "load_s": round(t_load, 3),
        "extract_s": round(cl.seconds, 3),
        "total_s": round(total, 3),
        "peak_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "ends": len(cl.endpoints),
        "junctions": len(cl.junctions),
    }


CASES = [
    ("tube", 80), ("tube", 120), ("tube", 300), ("tube", 600), ("tube-sub", 1), ("tube-sub", 2),
    ("tree", 0), ("tree", 1), ("tree", 2),
    ("blob", 10_000), ("blob", 50_000), ("blob", 200_000), ("chamber", 0),
    ("box", 1000), ("box", 10_000),
]  # fmt: skip


def _case(kind: str, arg: float, pythonpath: str | None) -> dict[str, Any]:
    """One case in a fresh interpreter, with ``autonav`` from ``pythonpath`` when given."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    try:
        res = subprocess.run(
            [sys.executable, __file__, "--one", kind, repr(arg)], env=env, capture_output=True, text=True, timeout=600
        )
    except subprocess.TimeoutExpired:
        return {"case": f"{kind}-{arg:g}", "family": kind, "error": "timeout 600 s"}
    if res.returncode != 0:
        return {"case": f"{kind}-{arg:g}", "family": kind, "error": f"exit {res.returncode}: {res.stderr[-300:]}"}
    return dict(json.loads(res.stdout.strip().splitlines()[-1]))


def _best(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if "error" not in r]
    return min(ok, key=lambda r: float(r["total_s"])) if ok else rows[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="experiments/out/centerline_scale")
    ap.add_argument("--baseline", default=None, help="another checkout to time side by side")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--one", nargs=2, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        print(json.dumps(_run(a.one[0], float(a.one[1]))))
        return
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for kind, arg in CASES:
        now, base = [], []
        for _ in range(max(1, a.repeat)):
            if a.baseline:
                base.append(_case(kind, arg, str(Path(a.baseline).resolve())))
            now.append(_case(kind, arg, None))
        rows.append(_best(now))
        if a.baseline:
            b = _best(base)
            rows[-1].update({"baseline_total_s": b.get("total_s"), "baseline_peak_mb": b.get("peak_mb")})
        r = rows[-1]
        print(
            f"{r['case']:16s} faces {r.get('faces', 0):>7} len {r.get('centerline_mm', 0):>8} mm "
            f"vol {r.get('volume_mm3', 0):>11} mm3 pitch {r.get('pitch_mm', 0):>6} mm  "
            f"{r.get('total_s', float('nan')):>6} s (load {r.get('load_s', float('nan'))} s)  "
            f"{r.get('peak_mb', float('nan')):>7} MB  E {r.get('ends', '-')} J {r.get('junctions', '-')} "
            + (f"baseline {r.get('baseline_total_s')} s {r.get('baseline_peak_mb')} MB " if a.baseline else "")
            + f"{r.get('error', '')}",
            flush=True,
        )
    keys = sorted({k for r in rows for k in r})
    with open(out / "scale.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    (out / "scale.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
