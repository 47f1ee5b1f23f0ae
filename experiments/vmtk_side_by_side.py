"""autonav's centerline and VMTK's, side by side on the same meshes: deviation and time.

VMTK (the Vascular Modeling Toolkit) is the reference tool for vessel centerlines. It is never a
dependency of autonav: it runs here in a scratch Python >= 3.12 environment (VMTK 1.5.2 ships
wheels for CPython 3.12 and 3.13 only)::

    python3.12 -m venv /tmp/vmtkenv && /tmp/vmtkenv/bin/pip install vmtk
    python experiments/vmtk_side_by_side.py prepare --out DIR --n 12       # autonav's venv
    taskset -c 0 python experiments/vmtk_side_by_side.py autonav --out DIR &   # side by side,
    taskset -c 1 /tmp/vmtkenv/bin/python experiments/vmtk_side_by_side.py vmtk --out DIR; wait   # one core each
    python experiments/vmtk_side_by_side.py compare --out DIR               # autonav's venv

``prepare`` writes the meshes and seeds: the real aorta (``../shared/data/vmtk-aorta``, closed
and capped, seeded at its inlet and two outlets as VMTK's shipped centerlines were), and
``--n`` tubes and ``--n`` Murray trees of up to depth 3 of the ``--suite`` (default ``standard``)
*cut open at their ends*: at each end of the generator's true centerline, the faces within 3
radii of it are sliced by the plane a quarter radius inside the end, across the axis, leaving
an open profile there. The first end is VMTK's source, the others its targets. ``autonav`` times autonav on each mesh as a
user's file (``prepare_lumen`` + ``extract_centerline``, one process, one core), at the same time
as ``vmtk`` on the other core.

``vmtk`` runs ``vmtkCenterlines`` on each mesh (lines resampled at 0.5 mm; the aorta seeded at
points; the cut meshes remeshed by ``vmtkSurfaceRemeshing`` first and seeded at their open
profiles, which VMTK caps) and
keeps the seconds (the centerline step alone, the file read excluded) and the lines with
VMTK's maximum inscribed sphere radius. ``compare`` scores autonav's graph against VMTK's lines
(:func:`autonav.planning.compare.score_against_polylines`: points within two radii of a line's
or the graph's ends left out, as for the shipped aorta figure), per family: mean and max
deviation in mm and in local radii, the radius error, and autonav's time over VMTK's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

AORTA = Path(__file__).resolve().parents[2] / "shared" / "data" / "vmtk-aorta"
AORTA_SEEDS = ([222.1, 175.9, 21.7], [[234.4, 101.3, 29.0], [210.2, 103.1, 31.7]])  # its README


def _ends(pieces) -> list[tuple[list[float], list[float], float]]:
    """The true centerline's ends: (point mm, outward unit direction, radius mm) each."""
    import numpy as np

    segs = [(np.array(p.start_mm), np.array(p.end_mm), p.radius_start_mm, p.radius_end_mm) for p in pieces]
    pts = [(a, b - a, ra) for a, b, ra, _ in segs] + [(b, b - a, rb) for a, b, _, rb in segs]
    out = []
    for k, (p, d, r) in enumerate(pts):
        # An end is a piece's end point that no other piece shares.
        if sum(1 for q, _, _ in pts if np.linalg.norm(q - p) < 1e-6) == 1:
            first = k < len(segs)  # a piece's start: outward is against the piece
            u = -d if first else d
            out.append((p.tolist(), (u / np.linalg.norm(u)).tolist(), float(r)))
    return out


def _cut_open(mesh, ends):
    """The mesh cut open at each end: sliced by the plane a quarter radius inside the end,
    across the axis, only near the end (a tortuous tube may cross that plane elsewhere)."""
    import numpy as np
    import trimesh

    m = mesh
    for p, u, r in ends:
        p, u = np.asarray(p), np.asarray(u)
        near = (np.linalg.norm(m.vertices[m.faces] - p, axis=2) < 3.0 * r).any(axis=1)
        b = trimesh.Trimesh(m.vertices, m.faces[~near], process=False)
        va, fa = trimesh.intersections.slice_faces_plane(m.vertices, m.faces[near], -u, p - 0.25 * r * u)[:2]
        m = trimesh.util.concatenate([trimesh.Trimesh(va, fa, process=False), b])
        m.merge_vertices()
        m.remove_unreferenced_vertices()
    # Keep the lumen's surface only (the slice can leave a sliver or two apart from it).
    parts = m.split(only_watertight=False)
    return max(parts, key=lambda s: len(s.faces)) if len(parts) > 1 else m


def _autonav(path: Path):
    """autonav on a mesh file as a user's: (seconds, the centerline graph)."""
    from autonav.geometry import prepare_lumen, read_mesh
    from autonav.planning.centerline import extract_centerline

    t0 = time.perf_counter()
    cl = extract_centerline(prepare_lumen(read_mesh(path), source=path.name))
    return time.perf_counter() - t0, cl


def prepare(out: Path, n: int, suite: str = "standard") -> None:
    import shutil

    import trimesh

    from autonav.bench.families import ensure_world
    from autonav.bench.suite import load_suite
    from autonav.world import load_world

    out.mkdir(parents=True, exist_ok=True)
    cases = []
    d = out / "aorta"
    d.mkdir(exist_ok=True)
    shutil.copy(AORTA / "aorta-surface.stl", d / "mesh.stl")
    cases.append({"id": "aorta", "family": "aorta", "source": AORTA_SEEDS[0], "targets": AORTA_SEEDS[1]})
    worlds = Path.home() / ".cache" / "autonav" / "suite-worlds"
    taken = {"tube": 0, "murray": 0}
    seen = set()
    for spec in load_suite(suite).worlds:
        if spec.family not in taken or taken[spec.family] >= n or spec.key in seen:
            continue
        if spec.family == "murray" and int(spec.params.get("depth", 9)) > 3:
            continue  # VMTK's remeshing of a large tree takes minutes
        seen.add(spec.key)
        folder = worlds / spec.key
        ensure_world(folder, spec.family, spec.params, spec.seed, spec.setup)
        w = load_world(folder / "world.toml")
        ends = _ends(w.truth_centerline)
        mesh = trimesh.Trimesh(w.lumen.mesh.vertices, w.lumen.mesh.faces, process=False)
        d = out / spec.key
        d.mkdir(exist_ok=True)
        _cut_open(mesh, ends).export(d / "mesh.stl")
        cases.append(
            {
                "id": spec.key,
                "family": spec.family,
                "source": ends[0][0],
                "targets": [e[0] for e in ends[1:]],
                "faces": len(mesh.faces),
                "r_min_mm": min(min(p.radius_start_mm, p.radius_end_mm) for p in w.truth_centerline),
            }
        )
        taken[spec.family] += 1
    (out / "cases.json").write_text(json.dumps(cases, indent=1))


def autonav(out: Path) -> None:
    """Time autonav on each mesh as a user's file (run beside ``vmtk``, each on its own core)."""
    for c in json.loads((out / "cases.json").read_text()):
        sec, cl = _autonav(out / c["id"] / "mesh.stl")
        (out / c["id"] / "autonav.json").write_text(json.dumps({"seconds": sec}))
        print(f"{c['id']:24s} autonav {sec:6.2f} s, {cl.graph.number_of_edges()} branches", flush=True)


def vmtk(out: Path) -> None:
    """Run in the VMTK environment (no autonav import)."""
    import numpy as np
    import vtk
    from vmtk import vmtkscripts, vtkvmtk
    from vtk.util.numpy_support import vtk_to_numpy

    cases = json.loads((out / "cases.json").read_text())
    for c in cases:
        reader = vtk.vtkSTLReader()
        reader.SetFileName(str(out / c["id"] / "mesh.stl"))
        reader.Update()
        clean = vtk.vtkCleanPolyData()  # an STL repeats each vertex per face
        clean.SetInputData(reader.GetOutput())
        clean.Update()
        surf = clean.GetOutput()
        remesh_s = 0.0
        if c["family"] != "aorta":
            # VMTK's Voronoi diagram needs a dense, even sampling of the wall; a generated tube's
            # rings and a tree's 35 mm sliver faces give degenerate lines ("target not reached").
            # Its own remeshing first, at a third of the thinnest true radius (0.2-0.6 mm).
            t0 = time.perf_counter()
            rm = vmtkscripts.vmtkSurfaceRemeshing()
            rm.Surface = surf
            rm.ElementSizeMode = "edgelength"
            rm.TargetEdgeLength = float(min(0.6, max(0.2, c["r_min_mm"] / 3.0)))
            rm.Execute()
            surf = rm.Surface
            remesh_s = time.perf_counter() - t0
        cl = vmtkscripts.vmtkCenterlines()
        cl.Surface = surf
        if c["family"] == "aorta":  # closed and capped: seeded at points, as the shipped lines were
            cl.SeedSelectorName = "pointlist"
            cl.SourcePoints = list(c["source"])
            cl.TargetPoints = [x for t in c["targets"] for x in t]
        else:  # open: VMTK caps each profile and seeds at the caps' centres (its usual input)
            tri = vtk.vtkTriangleFilter()
            tri.SetInputData(surf)
            tri.Update()
            capper = vtkvmtk.vtkvmtkCapPolyData()
            capper.SetInputData(tri.GetOutput())
            capper.SetDisplacement(0.0)
            capper.SetInPlaneDisplacement(0.0)
            capper.Update()
            ids = capper.GetCapCenterIds()
            centres = np.array([capper.GetOutput().GetPoint(ids.GetId(k)) for k in range(ids.GetNumberOfIds())])

            def profile(q: list[float], centres: np.ndarray = centres) -> int:
                return int(np.argmin(np.linalg.norm(centres - np.asarray(q), axis=1)))

            cl.SeedSelectorName = "profileidlist"
            cl.SourceIds = [profile(c["source"])]
            cl.TargetIds = [profile(t) for t in c["targets"]]
        t0 = time.perf_counter()
        cl.AppendEndPoints = 1
        cl.Resampling = 1
        cl.ResamplingStepLength = 0.5
        cl.Execute()
        sec = time.perf_counter() - t0
        poly = cl.Centerlines
        pts = vtk_to_numpy(poly.GetPoints().GetData()).astype(float)
        rad = vtk_to_numpy(poly.GetPointData().GetArray("MaximumInscribedSphereRadius")).astype(float)
        lines = []
        for i in range(poly.GetNumberOfCells()):
            ids = poly.GetCell(i).GetPointIds()
            idx = np.array([ids.GetId(k) for k in range(ids.GetNumberOfIds())])
            lines.append({"points_mm": pts[idx].tolist(), "radius_mm": rad[idx].tolist()})
        (out / c["id"] / "vmtk.json").write_text(json.dumps({"seconds": sec, "remesh_s": remesh_s, "lines": lines}))
        print(f"{c['id']:24s} vmtk {sec:6.2f} s (remesh {remesh_s:.1f} s), {len(lines)} lines", flush=True)


def compare(out: Path) -> None:
    import numpy as np

    from autonav.planning.compare import score_against_polylines

    cases = json.loads((out / "cases.json").read_text())
    rows = []
    for c in cases:
        v = json.loads((out / c["id"] / "vmtk.json").read_text())
        _, cl = _autonav(out / c["id"] / "mesh.stl")  # the same graph as the timed step's (deterministic)
        pts = [np.asarray(ln["points_mm"]) for ln in v["lines"]]
        rad = [np.asarray(ln["radius_mm"]) for ln in v["lines"]]
        # VMTK's backtracing can stop short ("target not reached"): a line shorter than half the
        # straight distance from the source to its nearest target is VMTK's failure, not a figure.
        src = np.asarray(c["source"])
        reach = min(float(np.linalg.norm(np.asarray(t) - src)) for t in c["targets"])
        lengths = [float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()) for q in pts]
        vmtk_failed = not lengths or min(lengths) < 0.5 * reach  # no line at all, or one stopped short
        s: dict = {}
        if not vmtk_failed:
            s = score_against_polylines(cl, pts, rad).as_dict()
            # VMTK's inlet-to-outlet lines cross a bifurcation separately, where the graph has one node.
            sj = score_against_polylines(cl, pts, rad, exclude_junction_radii=1.0).as_dict()
            s["max_dev_mm_outside_junctions"] = sj["max_dev_mm"]
            s["max_dev_rel_outside_junctions"] = sj["max_dev_rel"]
        rows.append(
            {
                "id": c["id"],
                "family": c["family"],
                "faces": c.get("faces"),
                "ends": 1 + len(c["targets"]),
                "autonav_ends": len(cl.endpoints),
                "autonav_s": json.loads((out / c["id"] / "autonav.json").read_text())["seconds"],
                "vmtk_s": v["seconds"],
                "vmtk_remesh_s": v.get("remesh_s", 0.0),
                "vmtk_failed": vmtk_failed,
                **s,
            }
        )
        r = rows[-1]
        print(
            f"{r['id']:24s} {r['family']:7s} ends {r['ends']:2d}/{r['autonav_ends']:2d} "
            f"autonav {r['autonav_s']:6.2f} s vmtk {r['vmtk_s']:6.2f} s  "
            + " ".join(f"{k} {v:.3g}" for k, v in s.items() if isinstance(v, float)),
            flush=True,
        )
    (out / "compare.json").write_text(json.dumps(rows, indent=1))
    lines = [
        f"{'family':7s} {'n':>3s} {'ends':>5s} {'mean dev mm':>11s} {'max dev mm':>10s} {'mean dev r':>10s} "
        f"{'max dev r':>9s} {'(1 r off joints)':>16s} {'radius err':>10s} {'coverage':>8s} {'autonav s':>9s} {'vmtk s':>7s} "
        f"{'remesh s':>8s} {'autonav/vmtk':>12s} {'with remesh':>11s}  (lumens where VMTK's line stopped short left out)"
    ]
    for fam in ("aorta", "tube", "murray"):
        rs = [r for r in rows if r["family"] == fam and not r["vmtk_failed"]]
        failed = [r["id"] for r in rows if r["family"] == fam and r["vmtk_failed"]]
        if failed:
            lines.append(f"# {fam}: VMTK gave no line or one that stopped short on {', '.join(failed)}")
        if not rs:
            continue
        a_s, v_s, m_s = (sum(r[k] for r in rs) for k in ("autonav_s", "vmtk_s", "vmtk_remesh_s"))
        lines.append(
            f"{fam:7s} {len(rs):3d} {sum(r['autonav_ends'] == r['ends'] for r in rs):2d}/{len(rs):<2d} "
            f"{np.mean([r['mean_dev_mm'] for r in rs]):11.3f} {max(r['max_dev_mm'] for r in rs):10.3f} "
            f"{np.mean([r['mean_dev_rel'] for r in rs]):10.3f} {max(r['max_dev_rel'] for r in rs):9.3f} "
            f"{max(r['max_dev_rel_outside_junctions'] for r in rs):16.3f} "
            f"{np.median([r['median_radius_err_rel'] for r in rs]):10.3f} {min(r['coverage'] for r in rs):8.3f} "
            f"{a_s:9.2f} {v_s:7.2f} {m_s:8.1f} {a_s / v_s:12.2f} {a_s / (v_s + m_s):11.3f}"
        )
    text = "\n".join(lines)
    print(text)
    (out / "table.txt").write_text(text + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("step", choices=["prepare", "autonav", "vmtk", "compare"])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=12, help="tubes and Murray trees each (prepare)")
    ap.add_argument("--suite", default="standard", help="the benchmark suite the lumens come from (prepare)")
    a = ap.parse_args()
    steps = {
        "prepare": lambda: prepare(a.out, a.n, a.suite),
        "autonav": lambda: autonav(a.out),
        "vmtk": lambda: vmtk(a.out),
    }
    steps["compare"] = lambda: compare(a.out)
    steps[a.step]()
    sys.stdout.flush()


if __name__ == "__main__":
    main()
