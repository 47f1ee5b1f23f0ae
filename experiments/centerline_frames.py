"""Flat phantoms in other frames: y-up and x-up exports, tilted out of their plane.

Run: ``python experiments/centerline_frames.py RUN_DIR [RUN_DIR ...] [--per-family 12]
[--out experiments/out/centerline_frames]``; each RUN_DIR holds the ``worlds/`` of an
``autonav bench run standard|heldout`` (their generated worlds, with exact truth).

A flat phantom designed in a CAD tool or exported as OBJ / glTF often has its plane in x-z
(y-up) or y-z, or comes tilted; the suite's worlds all lie in the x-y plane. This takes the
suite's flat worlds (every world whose z extent is at most half its smaller in-plane extent),
the first ``--per-family`` of each family by world id, and turns each lumen and its true
centerline into four frames: as generated (z-up), y-up, x-up (exact axis permutations), and
tilted by a rotation drawn from the world's id (at least 20 degrees out of the plane). Each is
extracted as a user's mesh would be (``prepare_lumen`` then ``extract_centerline``) and scored as
the benchmark scores it (topology against the generator's, deviation outside the junctions'
overlap zones; a shallow maze's radius taken as its corridors' half-width, the generator's
being the half-depth). With ``--shallow N`` it also generates N mazes of shallow corridors
(depth 0.25-0.65 of the width, which the suites lack) from seeds ``--shallow-seed`` + k.
``PYTHONPATH=CHECKOUT`` runs it on other code. Prints per family and frame:
lumens, topology right, mean deviation over 0.1 r, max over 0.3 r, median and max seconds;
writes ``frames.csv`` under ``--out``.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import networkx as nx
import numpy as np
import trimesh

from autonav.bench.families import ensure_world, read_truth
from autonav.errors import MeshError
from autonav.geometry import prepare_lumen
from autonav.planning.centerline import extract_centerline
from autonav.planning.compare import score_against_pieces
from autonav.world import TruthPiece, load_world

FRAMES = ("z-up", "y-up", "x-up", "tilted")


def read_params(folder: Path) -> dict[str, float]:
    """The generator's parameters of a world folder."""
    return dict(json.loads((folder / "truth.json").read_text())["generator"].get("params", {}))


def _tilt(key: str) -> np.ndarray:
    """A rotation drawn from ``key``: a random axis, 20-70 degrees out of the x-y plane."""
    rng = np.random.default_rng(int(hashlib.sha256(key.encode()).hexdigest()[:8], 16))
    a, b, c = rng.uniform(0, 2 * math.pi), math.radians(rng.uniform(20.0, 70.0)), rng.uniform(0, 2 * math.pi)
    return np.asarray(trimesh.transformations.euler_matrix(a, b, c, "rzxz")[:3, :3])


def _frame(name: str, key: str) -> np.ndarray:
    """The rotation of frame ``name`` (one of FRAMES); the tilt is drawn from ``key``."""
    if name == "tilted":
        return _tilt(key)
    return {
        "z-up": np.eye(3),
        "y-up": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # the phantom's z along y
        "x-up": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),  # its z along x
    }[name]


def _flat_worlds(run_dirs: list[Path], per_family: int) -> list[Path]:
    by_family: dict[str, list[Path]] = defaultdict(list)
    for run in run_dirs:
        for folder in sorted((run / "worlds").iterdir()):
            if not (folder / "world.toml").exists():
                continue
            ext = np.ptp(np.asarray(trimesh.load(folder / "lumen.stl", process=False).vertices), axis=0)
            if ext[2] <= 0.5 * min(ext[0], ext[1]):
                by_family[folder.name.rsplit("-", 1)[0]].append(folder)
    return [f for fam in sorted(by_family) for f in by_family[fam][:per_family]]


def _shallow_mazes(folder: Path, n: int, seed0: int) -> list[Path]:
    """``n`` generated mazes of shallow corridors (depth 0.25-0.65 of the width; the suites' are
    0.67-1.5), parameters drawn from seed ``seed0`` + k, written under ``folder``."""
    out = []
    for k in range(n):
        rng = np.random.default_rng(seed0 + k)
        width = float(rng.uniform(5.0, 7.0))
        height = round(width * float(rng.uniform(0.25, 0.65)), 3)
        params = {
            "rows": int(rng.integers(3, 6)),
            "cols": int(rng.integers(3, 7)),
            "cell_mm": round(float(rng.uniform(10.0, 14.0)), 3),
            "width_mm": round(width, 3),
            "height_mm": height,
            "robot_diameter_mm": round(0.6 * height, 3),
            "algorithm": ["backtracker", "prim", "kruskal", "wilson"][k % 4],
            "braid": [0.0, 0.0, 0.5][k % 3],
        }
        f = folder / f"shallow-{seed0 + k}"
        ensure_world(f, "maze", params, seed0 + k, {})
        out.append(f)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", type=Path)
    ap.add_argument("--per-family", type=int, default=12)
    ap.add_argument("--shallow", type=int, default=0, help="also this many generated shallow mazes")
    ap.add_argument("--shallow-seed", type=int, default=0)
    ap.add_argument("--worlds", type=Path, default=Path.home() / ".cache/autonav/shallow-mazes", help="where they go")
    ap.add_argument("--out", type=Path, default=Path("experiments/out/centerline_frames"))
    args = ap.parse_args()
    rows: list[dict[str, object]] = []
    folders = _flat_worlds(args.runs, args.per_family)
    if args.shallow:
        folders += _shallow_mazes(args.worlds, args.shallow, args.shallow_seed)
    for folder in folders:
        world = load_world(folder)
        truth = read_truth(folder)
        base = trimesh.load(folder / "lumen.stl", process=False)
        for frame in FRAMES:
            r = _frame(frame, folder.name)
            mesh = trimesh.Trimesh(np.asarray(base.vertices) @ r.T, np.asarray(base.faces), process=False)
            # A shallow corridor's radius in its plane is its half-width (as for the thin-wall
            # script's flat serpentines): its corners and ends scale with that, not the depth.
            half_width = read_params(folder).get("width_mm", 0.0) / 2 if folder.name.startswith("shallow-") else 0.0
            pieces = [
                TruthPiece(
                    tuple(r @ np.asarray(p.start_mm)),
                    tuple(r @ np.asarray(p.end_mm)),
                    max(p.radius_start_mm, half_width),
                    max(p.radius_end_mm, half_width),
                )
                for p in world.truth_centerline
            ]
            row: dict[str, object] = {"world": folder.name, "family": folder.name.rsplit("-", 1)[0], "frame": frame}
            t0 = time.perf_counter()
            try:
                cl = extract_centerline(prepare_lumen(mesh, folder.name))
            except MeshError as exc:
                row.update(topology_right=False, error=str(exc))
                rows.append(row)
                continue
            dt = time.perf_counter() - t0
            g = nx.Graph(cl.graph)
            loops = cl.graph.number_of_edges() - g.number_of_nodes() + nx.number_connected_components(g)
            found = (len(cl.endpoints), len(cl.junctions), loops)
            sc = score_against_pieces(cl, pieces, junction_zone="overlap")
            row.update(
                found="/".join(map(str, found)),
                truth=f"{truth['ends']}/{truth['junctions']}/{truth['loops']}",
                topology_right=found == (truth["ends"], truth["junctions"], truth["loops"]),
                mean_dev_rel=round(sc.mean_dev_rel, 4),
                max_dev_rel=round(sc.max_dev_rel, 4),
                max_dev_mm=round(sc.max_dev_mm, 4),
                seconds=round(dt, 3),
            )
            rows.append(row)
            print(
                f"{folder.name:22s} {frame:6s} {row['found']:>8s} / {row['truth']:8s} "
                f"mean {sc.mean_dev_rel:6.3f} max {sc.max_dev_rel:6.3f} {dt:5.2f} s",
                flush=True,
            )
    print(
        f"\n{'family':8s} {'frame':6s} {'lumens':>6s} {'topology':>8s} {'mean>0.1r':>9s} {'max>0.3r':>8s} {'s p50':>6s} {'s max':>6s}"
    )
    groups: dict[tuple[str, str], list[dict[str, object]]] = defaultdict(list)
    for row in rows:
        groups[(str(row["family"]), str(row["frame"]))].append(row)
    for (fam, frame), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], FRAMES.index(kv[0][1]))):
        ok = [r for r in rs if "error" not in r]
        secs = [float(r["seconds"]) for r in ok]  # type: ignore[arg-type]
        print(
            f"{fam:8s} {frame:6s} {len(rs):6d} {sum(bool(r['topology_right']) for r in rs):8d} "
            f"{sum(float(r['mean_dev_rel']) > 0.1 for r in ok):9d} {sum(float(r['max_dev_rel']) > 0.3 for r in ok):8d} "  # type: ignore[arg-type]
            f"{statistics.median(secs) if secs else float('nan'):6.2f} {max(secs, default=float('nan')):6.2f}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    keys = [
        "world",
        "family",
        "frame",
        "truth",
        "found",
        "topology_right",
        "mean_dev_rel",
        "max_dev_rel",
        "max_dev_mm",
        "seconds",
        "error",
    ]
    with (args.out / "frames.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    return 0 if all(bool(r["topology_right"]) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
