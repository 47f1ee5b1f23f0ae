"""Lumens made outside the benchmark's generators: the centerline's topology, time and repairs.

Run: ``python experiments/centerline_outside.py [--out experiments/out/centerline_outside]
[--cases "NAME;NAME"]``

Each mesh is built here by other means than ``autonav.worldgen`` (manifold3d unions of
capsules, trimesh primitives, hand-swept tubes) and in the forms a user's file takes: mixed or
inside-out winding, a vertex soup, faces written twice, a model in metres, coordinates far from
the origin, open ends cut straight or obliquely, pinholes in the wall, a hole whose rim touches
itself, a speck inside the lumen, a phantom block with a channel cavity, tight coils and tubes a
tenth of a millimetre apart. The truth is the topology the shape has by construction (ends,
junctions, independent loops; a blob is one node); a hairpin of two overlapping capsules is left
out (its overlap is a genuine fork). Prints one row per mesh and writes ``outside.csv``; exits 1 when any topology
is wrong or a mesh is refused.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections.abc import Callable
from pathlib import Path

import manifold3d as m3
import networkx as nx
import numpy as np
import trimesh

from autonav.errors import MeshError
from autonav.geometry import prepare_lumen
from autonav.planning.centerline import extract_centerline


def _tm(man: m3.Manifold) -> trimesh.Trimesh:
    g = man.to_mesh64()
    return trimesh.Trimesh(np.asarray(g.vert_properties)[:, :3], np.asarray(g.tri_verts), process=False)


def _cyl(p0: tuple[float, ...], p1: tuple[float, ...], r: float, seg: int = 48) -> m3.Manifold:
    a, b = np.asarray(p0, float), np.asarray(p1, float)
    d = b - a
    length = float(np.linalg.norm(d))
    u = d / length
    axis = np.cross([0.0, 0.0, 1.0], u)
    s = float(np.linalg.norm(axis))
    if s > 1e-9:
        m = trimesh.transformations.rotation_matrix(float(np.arctan2(s, u[2])), axis)
    else:
        m = np.eye(4) if u[2] > 0 else trimesh.transformations.rotation_matrix(np.pi, [1.0, 0.0, 0.0])
    m[:3, 3] = a
    return m3.Manifold.cylinder(length, r, r, seg).transform(m[:3, :4])


def _sph(p: tuple[float, ...], r: float, seg: int = 48) -> m3.Manifold:
    return m3.Manifold.sphere(r, seg).translate(tuple(float(x) for x in p))


def _capsule(p0: tuple[float, ...], p1: tuple[float, ...], r: float) -> m3.Manifold:
    return _cyl(p0, p1, r) + _sph(p0, r) + _sph(p1, r)


def _sweep(path: np.ndarray, r: float, n: int = 24, caps: bool = True) -> trimesh.Trimesh:
    """A tube of radius r along a polyline (rings by parallel transport), capped by fans."""
    t = np.gradient(path, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    cur = np.cross(t[0], [0.0, 0.0, 1.0]) if abs(t[0][2]) < 0.9 else np.cross(t[0], [1.0, 0.0, 0.0])
    normals = []
    for ti in t:
        cur = cur - (cur @ ti) * ti
        cur /= np.linalg.norm(cur)
        normals.append(cur)
    nrm = np.array(normals)
    bin_ = np.cross(t, nrm)
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.cos(ang)[None, :, None] * nrm[:, None, :] + np.sin(ang)[None, :, None] * bin_[:, None, :]
    v = (path[:, None, :] + r * ring).reshape(-1, 3)
    m = len(path)
    i, k = np.meshgrid(np.arange(m - 1), np.arange(n), indexing="ij")
    a0, a1 = i * n + k, i * n + (k + 1) % n
    b0, b1 = a0 + n, a1 + n
    f = np.vstack([np.stack([a0, b0, a1], -1).reshape(-1, 3), np.stack([a1, b0, b1], -1).reshape(-1, 3)])
    if caps:
        c0, c1 = len(v), len(v) + 1
        v = np.vstack([v, path[0], path[-1]])
        kk = np.arange(n)
        f = np.vstack(
            [
                f,
                np.column_stack([np.full(n, c0), (kk + 1) % n, kk]),
                np.column_stack([np.full(n, c1), (m - 1) * n + kk, (m - 1) * n + (kk + 1) % n]),
            ]
        )
    mesh = trimesh.Trimesh(v, f, process=False)
    if caps and mesh.volume < 0:
        mesh.invert()
    return mesh


def _flip(mesh: trimesh.Trimesh, share: float, seed: int) -> trimesh.Trimesh:
    f = np.asarray(mesh.faces).copy()
    sel = np.random.default_rng(seed).random(len(f)) < share
    f[sel] = f[sel][:, ::-1]
    return trimesh.Trimesh(np.asarray(mesh.vertices), f, process=False)


def _soup(m: trimesh.Trimesh) -> trimesh.Trimesh:
    """Every face with its own three vertices (an STL file's vertex soup)."""
    return trimesh.Trimesh(m.triangles.reshape(-1, 3), np.arange(3 * len(m.faces)).reshape(-1, 3), process=False)


def _twice(m: trimesh.Trimesh, k: int) -> trimesh.Trimesh:
    """The first k faces written a second time."""
    return trimesh.Trimesh(m.vertices, np.vstack([m.faces, m.faces[:k]]), process=False)


def _y() -> trimesh.Trimesh:
    return _tm(
        _capsule((0, 0, 0), (30, 0, 0), 2.5)
        + _capsule((0, 0, 0), (-15, 26, 0), 2.5)
        + _capsule((0, 0, 0), (-15, -26, 0), 2.5)
    )


def _open_oblique() -> trimesh.Trimesh:
    t = np.linspace(0, 1, 150)
    tube = _sweep(np.column_stack([60 * t, 8 * np.sin(3 * t), 0 * t]), 2.0, caps=False)
    v = np.asarray(tube.vertices).copy()
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    for ring in range(10):  # shear the first rings: a cut about 27 degrees off square
        v[ring * 24 : (ring + 1) * 24, 0] += (1 - ring / 10) * np.cos(ang)
    return trimesh.Trimesh(v, tube.faces, process=False)


def _pinholes() -> trimesh.Trimesh:
    t = np.linspace(0, 1, 120)
    tube = _sweep(np.column_stack([40 * t, 0 * t, 0 * t]), 2.0, caps=False)
    cen = tube.triangles_center
    drop = np.zeros(len(tube.faces), bool)
    drop[np.argsort(np.linalg.norm(cen - [20, 2, 0], axis=1))[:4]] = True  # a hole whose rim touches itself
    drop[np.argmin(np.linalg.norm(cen - [8, 0, 2], axis=1))] = True  # one missing face
    return trimesh.Trimesh(tube.vertices, tube.faces[~drop], process=False)


def _coil(gap: float, turns: float = 3.0) -> trimesh.Trimesh:
    t = np.linspace(0, 2 * np.pi * turns, int(200 * turns))
    pitch = 4.0 + gap  # tube diameter 4 mm: the walls of neighbouring turns are `gap` apart
    return _sweep(np.column_stack([12 * np.cos(t), 12 * np.sin(t), pitch * t / (2 * np.pi)]), 2.0)


def _cases() -> dict[str, tuple[Callable[[], trimesh.Trimesh], tuple[int, int, int]]]:
    y = _y
    speck = trimesh.creation.icosphere(2, 0.5)
    speck.apply_translation([30.0, 0.0, 0.0])
    return {
        "torus": (lambda: trimesh.creation.torus(20, 3, major_sections=96, minor_sections=24), (0, 0, 1)),
        "capsule": (lambda: trimesh.creation.capsule(60, 2, count=[32, 32]), (2, 0, 0)),
        "Y 120 deg": (y, (3, 1, 0)),
        "plus, 4 arms": (
            lambda: _tm(_capsule((-30, 0, 0), (30, 0, 0), 2) + _capsule((0, -30, 0), (0, 30, 0), 2)),
            (4, 1, 0),
        ),
        "3-D cross, 6 arms": (
            lambda: _tm(
                _capsule((-25, 0, 0), (25, 0, 0), 2)
                + _capsule((0, -25, 0), (0, 25, 0), 2)
                + _capsule((0, 0, -25), (0, 0, 25), 2)
            ),
            (6, 1, 0),
        ),
        "H (two junctions)": (
            lambda: _tm(
                _capsule((0, -30, 0), (0, 30, 0), 2)
                + _capsule((25, -30, 0), (25, 30, 0), 2)
                + _cyl((0, 0, 0), (25, 0, 0), 1.5)
            ),
            (4, 2, 0),
        ),
        "thin side branch r 0.8 on r 5": (
            lambda: _tm(_capsule((0, 0, 0), (80, 0, 0), 5) + _capsule((40, 0, 0), (40, 30, 10), 0.8)),
            (3, 1, 0),
        ),
        "loop with tails": (
            lambda: _tm(
                _capsule((-40, 0, 0), (-15, 0, 0), 2)
                + _capsule((15, 0, 0), (40, 0, 0), 2)
                + _capsule((-15, 0, 0), (0, 15, 0), 2)
                + _capsule((0, 15, 0), (15, 0, 0), 2)
                + _capsule((-15, 0, 0), (0, -15, 0), 2)
                + _capsule((0, -15, 0), (15, 0, 0), 2)
            ),
            (2, 2, 1),
        ),
        "chamber on a tube": (lambda: _tm(_capsule((-40, 0, 0), (40, 0, 0), 2) + _sph((0, 6, 0), 8)), (2, 0, 0)),
        "aneurysm at a fork": (
            lambda: _tm(
                _capsule((-30, 0, 0), (0, 0, 0), 2.5)
                + _capsule((0, 0, 0), (25, 15, 0), 2)
                + _capsule((0, 0, 0), (25, -15, 0), 2)
                + _sph((3, 0, 4), 5)
            ),
            (3, 1, 0),
        ),
        "coarse 8-sided elbow": (
            lambda: _tm(
                _cyl((0, 0, 0), (30, 0, 0), 3, 8) + _cyl((30, 0, 0), (30, 30, 0), 3, 8) + _sph((30, 0, 0), 3, 8)
            ),
            (2, 0, 0),
        ),
        "sliver cylinder": (lambda: trimesh.creation.cylinder(radius=2, height=80, sections=64), (2, 0, 0)),
        "U-turn": (
            lambda: _sweep(
                np.vstack(
                    [
                        np.column_stack([np.linspace(0, 40, 80), np.full(80, -6.0), np.zeros(80)]),
                        np.column_stack(
                            [
                                40 + 6 * np.cos(np.linspace(-np.pi / 2, np.pi / 2, 60)[1:-1]),
                                6 * np.sin(np.linspace(-np.pi / 2, np.pi / 2, 60)[1:-1]),
                                np.zeros(58),
                            ]
                        ),
                        np.column_stack([np.linspace(40, 0, 80), np.full(80, 6.0), np.zeros(80)]),
                    ]
                ),
                2.0,
            ),
            (2, 0, 0),
        ),
        "coil, turns 0.5 mm apart": (lambda: _coil(0.5), (2, 0, 0)),
        "coil, turns 0.2 mm apart": (lambda: _coil(0.2), (2, 0, 0)),
        "two tubes 0.1 mm apart": (
            lambda: _tm(_capsule((0, 0, 0), (40, 0, 0), 2) + _capsule((0, 4.1, 0), (40, 4.1, 0), 2)),
            (4, 0, 0),
        ),
        "U of boxes, 0.3 mm wall": (
            lambda: _tm(
                m3.Manifold.cube((40, 4, 4))
                + m3.Manifold.cube((40, 4, 4)).translate((0, 4.3, 0))
                + m3.Manifold.cube((4, 8.3, 4)).translate((40, 0, 0))
            ),
            (2, 0, 0),
        ),
        "1000 mm tube, r 1": (
            lambda: _sweep(
                np.column_stack(
                    [
                        1000 * np.linspace(0, 1, 2000),
                        30 * np.sin(20 * np.linspace(0, 1, 2000)),
                        20 * np.cos(13 * np.linspace(0, 1, 2000)),
                    ]
                ),
                1.0,
                16,
            ),
            (2, 0, 0),
        ),
        "block with a channel cavity": (
            lambda: _tm(
                m3.Manifold.cube((60, 60, 30), True)
                - (_capsule((-20, 0, 0), (0, 0, 0), 2) + _capsule((0, 0, 0), (0, 20, 5), 2))
            ),
            (2, 0, 0),
        ),
        "Y, mixed winding (40 %)": (lambda: _flip(_y(), 0.4, 0), (3, 1, 0)),
        "Y, inside out": (lambda: _flip(_y(), 1.0, 0), (3, 1, 0)),
        "Y, vertex soup": (lambda: _soup(_y()), (3, 1, 0)),
        "Y, 50 faces written twice": (lambda: _twice(_y(), 50), (3, 1, 0)),
        "Y in metres": (lambda: _y().apply_scale(0.001), (3, 1, 0)),
        "Y 1e5 mm from the origin": (lambda: _y().apply_translation([1e5, -2e5, 3e4]), (3, 1, 0)),
        "open tube, oblique cut": (_open_oblique, (2, 0, 0)),
        "open tube, 2 pinholes": (_pinholes, (2, 0, 0)),
        "tube with a speck inside": (
            lambda: trimesh.util.concatenate([_tm(_capsule((0, 0, 0), (60, 0, 0), 4)), speck]),
            (2, 0, 0),
        ),
        "coil, 461k faces": (lambda: _coil(2.0).subdivide().subdivide(), (2, 0, 0)),
        # A blob's centerline is one node (an end with no branch), as for the suite's chambers.
        "sphere, 328k faces": (lambda: trimesh.creation.icosphere(subdivisions=7, radius=10.0), (1, 0, 0)),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("experiments/out/centerline_outside"))
    ap.add_argument("--cases", default="", help="case names separated by ; (default: all)")
    args = ap.parse_args()
    cases = _cases()
    names = [c.strip() for c in args.cases.split(";") if c.strip()] or list(cases)
    rows = []
    bad = 0
    print(f"{'case':32s} {'faces':>7s}  ends  junc loops  {'pitch mm':>8s} {'s':>6s}  repairs")
    for name in names:
        build, (e, j, loops) = cases[name]
        mesh = build()
        row: dict[str, object] = {"case": name, "faces": len(mesh.faces), "truth": f"{e}/{j}/{loops}"}
        try:
            t0 = time.perf_counter()
            lumen = prepare_lumen(mesh, name)
            cl = extract_centerline(lumen)
            dt = time.perf_counter() - t0
        except MeshError as exc:
            bad += 1
            row.update(ok=False, error=str(exc))
            print(f"{name:32s} {len(mesh.faces):7d}  REFUSED: {exc}")
            rows.append(row)
            continue
        g = nx.Graph(cl.graph)
        found = (len(cl.endpoints), len(cl.junctions), cl.graph.number_of_edges() - g.number_of_nodes() + cl.components)
        ok = found == (e, j, loops)
        bad += not ok
        row.update(
            ok=ok,
            found="/".join(map(str, found)),
            pitch_mm=round(cl.pitch_mm, 6),
            seconds=round(dt, 3),
            repairs="; ".join(lumen.repairs),
        )
        mark = " " if ok else "*"
        print(
            f"{name:32s} {len(mesh.faces):7d} {mark}{found[0]}/{e:<3d}{found[1]}/{j:<3d}{found[2]}/{loops:<3d}"
            f" {cl.pitch_mm:8.4g} {dt:6.2f}  {'; '.join(lumen.repairs)}",
            flush=True,
        )
        rows.append(row)
    keys = ["case", "faces", "truth", "found", "ok", "pitch_mm", "seconds", "repairs", "error"]
    return write_rows(args.out / "outside.csv", keys, rows, bad)


def write_rows(path: Path, keys: list[str], rows: list[dict[str, object]], bad: int) -> int:
    """Write the rows as CSV, print how many were right, and return the exit code (1 if any wrong)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
    print(f"{len(rows) - bad} of {len(rows)} right (found/truth as ends/junctions/loops; * marks a wrong one)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
