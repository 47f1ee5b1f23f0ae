"""Score an extracted centerline against a reference: analytic pieces or another tool's polylines.

Used by the tests and by ``experiments/bench_centerline.py`` so both report the same figures.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import networkx as nx
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from autonav.planning.centerline import CenterlineGraph
from autonav.world import TruthPiece

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CenterlineScore:
    """Agreement between an extracted centerline and a reference (mm).

    ``*_rel`` figures are divided by the local reference radius. Points within one radius of
    the reference's ends and junctions are excluded (a medial axis legitimately bends there).
    """

    n_points: int
    mean_dev_mm: float
    max_dev_mm: float
    mean_dev_rel: float
    max_dev_rel: float
    median_radius_err_rel: float
    endpoints: int
    junctions: int
    ref_endpoints: int
    ref_junctions: int
    coverage: float

    def as_dict(self) -> dict[str, float | int]:
        return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def _point_segment(p: FloatArray, a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Distance (n, m) from points to segments and the segment parameter t (n, m)."""
    ab = b - a
    ap = p[:, None, :] - a[None]
    t = np.clip(np.einsum("nmk,mk->nm", ap, ab) / np.maximum(np.einsum("mk,mk->m", ab, ab), 1e-12), 0, 1)
    q = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - q, axis=2), t


def truth_nodes(pieces: Sequence[TruthPiece]) -> tuple[nx.Graph, dict[tuple[float, ...], float]]:
    g = nx.Graph()
    rad: dict[tuple[float, ...], float] = {}
    for pc in pieces:
        a, b = tuple(np.round(pc.start_mm, 4)), tuple(np.round(pc.end_mm, 4))
        g.add_edge(a, b)
        rad[a] = max(rad.get(a, 0.0), pc.radius_start_mm)
        rad[b] = max(rad.get(b, 0.0), pc.radius_end_mm)
    return g, rad


def score_against_pieces(
    cl: CenterlineGraph, pieces: Sequence[TruthPiece], junction_zone: str = "radius"
) -> CenterlineScore:
    """Compare with analytic straight/conical pieces (a generated world's truth).

    Parameters
    ----------
    junction_zone : {"radius", "overlap"}
        How much around a junction is excluded: one radius, or the whole zone where the
        branches' tubes still overlap (r / sin(theta / 2) for the smallest angle theta between
        branches), inside which the medial axis is not the pieces' axes; with "overlap" the
        zone at a closed end is 1.5 r (the medial axis ends about a radius before the end wall
        and bends into its corners).
    """
    pts, rad = cl.all_points()
    a = np.array([p.start_mm for p in pieces], float)
    b = np.array([p.end_mm for p in pieces], float)
    r0 = np.array([p.radius_start_mm for p in pieces])
    r1 = np.array([p.radius_end_mm for p in pieces])
    d, t = _point_segment(pts, a, b)
    k = np.argmin(d, axis=1)
    dev = d[np.arange(len(pts)), k]
    tk = t[np.arange(len(pts)), k]
    r_true = r0[k] + (r1[k] - r0[k]) * tk
    g, node_r = truth_nodes(pieces)
    special = [n for n in g.nodes if g.degree(n) != 2]
    # Also exclude corners where pieces meet at an angle: the true line has a kink there.
    for n in g.nodes:
        if g.degree(n) == 2:
            u, v = list(g.neighbors(n))
            e1 = np.subtract(n, u) / np.linalg.norm(np.subtract(n, u))
            e2 = np.subtract(v, n) / np.linalg.norm(np.subtract(v, n))
            if float(np.dot(e1, e2)) < 0.99:
                special.append(n)
    keep = np.ones(len(pts), bool)
    for n in special:
        zone = node_r[n]
        if junction_zone == "overlap" and g.degree(n) >= 3:
            dirs = [np.subtract(m, n) / np.linalg.norm(np.subtract(m, n)) for m in g.neighbors(n)]
            ang = min(np.arccos(np.clip(np.dot(a_, b_), -1, 1)) for i, a_ in enumerate(dirs) for b_ in dirs[i + 1 :])
            zone = node_r[n] / max(np.sin(ang / 2), 1e-3)
        elif junction_zone == "overlap" and g.degree(n) == 1:
            zone = 1.5 * node_r[n]
        keep &= np.linalg.norm(pts - np.array(n), axis=1) > zone
    ends = sum(1 for n in g.nodes if g.degree(n) == 1)
    juncs = sum(1 for n in g.nodes if g.degree(n) >= 3)
    # Coverage: fraction of the true length within one radius of an extracted point.
    samples = []
    for pc in pieces:
        L = np.linalg.norm(np.subtract(pc.end_mm, pc.start_mm))
        s = np.linspace(0, 1, max(2, int(L / 0.5)))
        samples.append(np.outer(1 - s, pc.start_mm) + np.outer(s, pc.end_mm))
    sm = np.vstack(samples)
    dc, _ = cKDTree(pts).query(sm)
    return _score(dev[keep], rad[keep], r_true[keep], cl, ends, juncs, float(np.mean(dc < 1.0 * np.max([r0.max(), 1]))))


def _score(
    dev: FloatArray, rad: FloatArray, r_true: FloatArray, cl: CenterlineGraph, ends: int, juncs: int, cov: float
) -> CenterlineScore:
    rel = dev / r_true
    if not len(dev):
        # Nothing extracted outside the ends' and junctions' zones (a lumen read as one blob):
        # no deviation to give, and no number that could pass for one.
        nan = float("nan")
        return CenterlineScore(0, nan, nan, nan, nan, nan, len(cl.endpoints), len(cl.junctions), ends, juncs, cov)
    return CenterlineScore(
        n_points=int(len(dev)),
        mean_dev_mm=float(dev.mean()),
        max_dev_mm=float(dev.max()),
        mean_dev_rel=float(rel.mean()),
        max_dev_rel=float(rel.max()),
        median_radius_err_rel=float(np.median(np.abs(rad - r_true) / r_true)),
        endpoints=len(cl.endpoints),
        junctions=len(cl.junctions),
        ref_endpoints=ends,
        ref_junctions=juncs,
        coverage=cov,
    )


def score_against_polylines(
    cl: CenterlineGraph,
    ref_points: Sequence[FloatArray],
    ref_radius: Sequence[FloatArray],
    exclude_end_radii: float = 2.0,
    exclude_junction_radii: float = 0.0,
) -> CenterlineScore:
    """Compare with reference polylines carrying a radius per point (e.g. VMTK's centerlines).

    Points of ``cl`` within ``exclude_end_radii`` x radius of a reference line's first or last
    point, or of the graph's own endpoints, are left out (VMTK's lines run to the cap centres,
    a medial axis stops about a radius inside). By default nothing is excluded at a junction;
    ``exclude_junction_radii`` > 0 leaves out that many of the junction's radii around each of
    the graph's junction nodes (VMTK's lines from the inlet to each outlet cross a bifurcation
    separately, where this graph has one node at the largest inscribed sphere).
    """
    ref = np.vstack(ref_points)
    rr = np.concatenate(ref_radius)
    pts, rad = cl.all_points()
    tree = cKDTree(ref)
    # Distance to the reference polyline (segments), not just its vertices.
    _, nn = tree.query(pts)
    dev = np.empty(len(pts))
    offsets = np.cumsum([0] + [len(p) for p in ref_points])
    r_true = rr[nn]
    for i, (p, j) in enumerate(zip(pts, nn, strict=True)):
        line = int(np.searchsorted(offsets, j, side="right") - 1)
        lo, hi = offsets[line], offsets[line + 1]
        cand = [(j - 1, j), (j, j + 1)]
        best = np.inf
        for s, e in cand:
            if s < lo or e >= hi:
                continue
            dd, _ = _point_segment(p[None], ref[s][None], ref[e][None])
            best = min(best, float(dd[0, 0]))
        dev[i] = best if np.isfinite(best) else float(np.linalg.norm(p - ref[j]))
    keep = np.ones(len(pts), bool)
    for ref_line in ref_points:
        for q in (ref_line[0], ref_line[-1]):
            _, jq = tree.query(q)
            keep &= np.linalg.norm(pts - q, axis=1) > exclude_end_radii * rr[jq]
    for n in cl.endpoints:
        p = cl.graph.nodes[n]["position_mm"]
        keep &= np.linalg.norm(pts - p, axis=1) > exclude_end_radii * cl.graph.nodes[n]["radius_mm"] + 1e-9
    if exclude_junction_radii > 0:
        for n in cl.junctions:
            p = cl.graph.nodes[n]["position_mm"]
            keep &= np.linalg.norm(pts - p, axis=1) > exclude_junction_radii * cl.graph.nodes[n]["radius_mm"]
    dc, _ = cKDTree(pts).query(ref)
    return _score(dev[keep], rad[keep], r_true[keep], cl, 0, 0, float(np.mean(dc < rr)))
