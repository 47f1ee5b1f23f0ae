"""Channels closer together than a voxel: topology and deviation against the truth.

Run: ``python experiments/centerline_thin_walls.py [--out experiments/out/centerline_thin_walls]
[--cases "NAME;NAME"]``

The pitch follows the thinnest *channel*; nothing made it follow the thinnest *wall* between two
channels. Two corridors either side of a wall thinner than about 1.7 voxels (a voxel's diagonal)
touch in the voxel grid, at faces when the wall is thinner than a voxel and at edges or corners
when it is seen obliquely, and 26-connected thinning then takes them as one. Each lumen here is
built with manifold3d and placed with a rotation written out here, so its true centerline is
known exactly:

- a U and a four-run serpentine of 4 x 4 mm square corridors, walls 0.2, 0.5 and 1.0 mm thick,
  tilted in 3-D by 0, 17 and 33 degrees;
- the same serpentine as a flat phantom (1.5 mm deep), turned in its plane by 0, 17, 33 and 45
  degrees;
- a coil of a 4 mm tube, its turns 0.1, 0.2 and 0.35 mm apart;
- two flat U corridors stacked 0.2, 0.5 and 1 mm apart and joined by a shaft, level and tilted.

Prints one row per lumen (ends / junctions / loops found against the truth, the mean and max
deviation over the local radius outside the 1.5 r zones at the ends and corners, seconds) and
writes ``thin_walls.csv``; exits 1 when any topology is wrong. Run it with ``PYTHONPATH`` set to
another checkout to see that code's rows on the same lumens.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import manifold3d as m3
import networkx as nx
import numpy as np
import trimesh
from centerline_outside import _sweep, _tm, write_rows

from autonav.errors import MeshError
from autonav.geometry import prepare_lumen
from autonav.planning.centerline import extract_centerline
from autonav.planning.compare import score_against_pieces
from autonav.world import TruthPiece

Path3 = list[tuple[float, float, float]]


def _rotation(deg: float, plane_only: bool) -> np.ndarray:
    """A rotation of ``deg`` about z, and unless ``plane_only`` also 0.7 ``deg`` about y, 0.3 about x."""
    a, b, c = (
        (math.radians(deg), 0.0, 0.0)
        if plane_only
        else (math.radians(deg), math.radians(0.7 * deg), math.radians(0.3 * deg))
    )
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rx = np.array([[1, 0, 0], [0, math.cos(c), -math.sin(c)], [0, math.sin(c), math.cos(c)]])
    return rz @ ry @ rx


def serpentine(runs: int, wall_mm: float, depth_mm: float = 4.0, width_mm: float = 4.0, length_mm: float = 40.0):
    """``runs`` parallel corridors ``wall_mm`` apart, joined alternately at their ends.

    Returns the manifold and its centre path (mm): from the closed end of run 0, through the
    middle of each connector, to the closed end of the last run.
    """
    step = width_mm + wall_mm
    h = 0.5 * width_mm
    zc = 0.5 * depth_mm
    parts = [m3.Manifold.cube((length_mm, width_mm, depth_mm)).translate((0, k * step, 0)) for k in range(runs)]
    path: Path3 = [(0.0, h, zc)]
    for k in range(runs - 1):
        x = length_mm if k % 2 == 0 else -width_mm
        parts.append(m3.Manifold.cube((width_mm, width_mm + step, depth_mm)).translate((x, k * step, 0)))
        path += [(x + h, k * step + h, zc), (x + h, (k + 1) * step + h, zc)]
    # The last run leaves its connector for the closed end at the other side.
    path.append((0.0 if runs % 2 == 0 else length_mm, (runs - 1) * step + h, zc))
    return m3.Manifold.batch_boolean(parts, m3.OpType.Add), path


def two_levels(floor_mm: float, depth_mm: float = 1.5):
    """Two flat U corridors (4 mm wide) stacked ``floor_mm`` apart, joined by a shaft at one end.

    Returns the manifold and its centre path: the lower U from its open run's closed end, down
    the shaft's middle, and along the upper U to the same place one level up.
    """
    lvl, _ = serpentine(2, 1.0, depth_mm=depth_mm)
    z1, z2 = 0.5 * depth_mm, 1.5 * depth_mm + floor_mm
    shaft = m3.Manifold.cube((4.0, 4.0, 2 * depth_mm + floor_mm)).translate((-4.0, 0.0, 0.0))
    man = lvl + lvl.translate((0.0, 0.0, depth_mm + floor_mm)) + shaft
    path: Path3 = [(0.0, 7.0, z1), (42.0, 7.0, z1), (42.0, 2.0, z1), (-2.0, 2.0, z1)]
    path += [(-2.0, 2.0, z2), (42.0, 2.0, z2), (42.0, 7.0, z2), (0.0, 7.0, z2)]
    return man, path


def coil(gap_mm: float, turns: float = 3.0, radius_mm: float = 2.0, coil_mm: float = 12.0):
    """A tube of ``radius_mm`` swept along a helix whose turns' walls are ``gap_mm`` apart; and the helix."""
    t = np.linspace(0, 2 * np.pi * turns, int(200 * turns))
    rise = 2 * radius_mm + gap_mm
    c = np.column_stack([coil_mm * np.cos(t), coil_mm * np.sin(t), rise * t / (2 * np.pi)])
    return _sweep(c, radius_mm), [tuple(p) for p in c]


def _placed(man: m3.Manifold, path: Path3, rot: np.ndarray) -> tuple[trimesh.Trimesh, Path3]:
    """The manifold as a mesh and its path, both turned by ``rot``."""
    mesh = _tm(man)
    mesh.vertices = mesh.vertices @ rot.T
    return mesh, [tuple(rot @ np.array(q)) for q in path]


def _pieces(path: Path3, r: float) -> list[TruthPiece]:
    return [TruthPiece(tuple(a), tuple(b), r, r) for a, b in zip(path[:-1], path[1:], strict=True)]


def _cases() -> list[tuple[str, trimesh.Trimesh, list[TruthPiece], tuple[int, int, int]]]:
    out = []
    for wall in (0.2, 0.5, 1.0):
        for runs, name in ((2, "U"), (4, "serpentine")):
            for deg in (0.0, 17.0, 33.0):
                mesh, p = _placed(*serpentine(runs, wall), _rotation(deg, plane_only=False))
                out.append((f"{name}, wall {wall} mm, tilted {deg:.0f} deg", mesh, _pieces(p, 2.0), (2, 0, 0)))
    for wall in (0.2, 0.5, 1.0):
        for deg in (0.0, 17.0, 33.0, 45.0):
            mesh, p = _placed(*serpentine(4, wall, depth_mm=1.5), _rotation(deg, plane_only=True))
            # A flat channel's radius in its plane is its half-width.
            out.append((f"flat serpentine, wall {wall} mm, turned {deg:.0f} deg", mesh, _pieces(p, 2.0), (2, 0, 0)))
    for gap in (0.1, 0.2, 0.35):
        mesh, path = coil(gap)
        out.append((f"coil, turns {gap} mm apart", mesh, _pieces(path, 2.0), (2, 0, 0)))
    for floor in (0.2, 0.5, 1.0):
        for deg in (0.0, 20.0):
            mesh, p = _placed(*two_levels(floor), _rotation(deg, plane_only=False))
            # As for the flat serpentines, the radius is the half-width (corners' zones scale with it).
            out.append((f"two flat levels {floor} mm apart, tilted {deg:.0f} deg", mesh, _pieces(p, 2.0), (2, 0, 0)))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("experiments/out/centerline_thin_walls"))
    ap.add_argument("--csv", default="thin_walls.csv", help="file name under --out")
    ap.add_argument("--cases", default="", help="lumen names separated by ; (default: all)")
    args = ap.parse_args()
    want = {c.strip() for c in args.cases.split(";") if c.strip()}
    rows = []
    bad = 0
    print(f"{'lumen':44s} {'faces':>6s}  ends junc loops  {'mean/r':>6s} {'max/r':>6s} {'pitch':>6s} {'s':>5s}")
    for name, mesh, pieces, truth in _cases():
        if want and name not in want:
            continue
        row: dict[str, object] = {"lumen": name, "faces": len(mesh.faces), "truth": "/".join(map(str, truth))}
        t0 = time.perf_counter()
        try:
            lumen = prepare_lumen(mesh, name)
            cl = extract_centerline(lumen)
        except MeshError as exc:
            bad += 1
            row.update(ok=False, error=str(exc))
            rows.append(row)
            print(f"{name:44s} {len(mesh.faces):6d}  REFUSED: {exc}")
            continue
        dt = time.perf_counter() - t0
        g = nx.Graph(cl.graph)
        found = (len(cl.endpoints), len(cl.junctions), cl.graph.number_of_edges() - g.number_of_nodes() + cl.components)
        ok = found == truth
        bad += not ok
        try:
            sc = score_against_pieces(cl, pieces, junction_zone="overlap")
            mean_rel, max_rel = sc.mean_dev_rel, sc.max_dev_rel
        except ValueError:  # code before 2026-12-25 on a lumen read as one node (nothing to score)
            mean_rel = max_rel = float("nan")
        row.update(
            ok=ok,
            found="/".join(map(str, found)),
            mean_dev_rel=round(mean_rel, 4),
            max_dev_rel=round(max_rel, 4),
            pitch_mm=round(cl.pitch_mm, 4),
            seconds=round(dt, 3),
        )
        rows.append(row)
        mark = " " if ok else "*"
        print(
            f"{name:44s} {len(mesh.faces):6d} {mark}{found[0]}/{truth[0]}  {found[1]}/{truth[1]}  {found[2]}/{truth[2]}"
            f"   {mean_rel:6.3f} {max_rel:6.3f} {cl.pitch_mm:6.3f} {dt:5.2f}",
            flush=True,
        )
    keys = ["lumen", "faces", "truth", "found", "ok", "mean_dev_rel", "max_dev_rel", "pitch_mm", "seconds", "error"]
    return write_rows(args.out / args.csv, keys, rows, bad)


if __name__ == "__main__":
    sys.exit(main())
