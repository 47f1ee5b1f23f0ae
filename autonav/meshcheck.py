"""Exact self-intersection test of a triangle mesh.

A lumen whose surface crosses itself has no well-defined inside, so it must be refused, but
only when that is certain: a voxel or volume comparison misfires on valid meshes at coarse
pitch. Here two triangles intersect when each one *crosses* the other's plane (vertices
strictly on both sides) and their two intersection intervals on the planes' common line
overlap by more than a length tolerance. Triangles that share a vertex are adjacent in the
surface and are not tested; touching (contact without crossing) and coplanar overlap are not
counted, so a refusal is never a rounding artefact.

Candidate pairs come from a bounding-volume hierarchy of the triangles' boxes walked against
itself, so the cost grows with the number of faces and of overlapping boxes, not with the
lumen's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Intersections:
    """Pairs of faces that cross each other.

    Attributes
    ----------
    pairs : (k, 2) int
        Face indices, ``pairs[:, 0] < pairs[:, 1]``.
    points_mm : (k, 3) float
        A point on each pair's crossing, mm, the mesh's frame.
    lengths_mm : (k,) float
        Length of each pair's crossing segment, mm.
    """

    pairs: IntArray
    points_mm: FloatArray
    lengths_mm: FloatArray

    @property
    def total_length_mm(self) -> float:
        """Summed length of the crossing segments, mm."""
        return float(self.lengths_mm.sum())

    def __len__(self) -> int:
        return len(self.pairs)


def _spread_bits(v: IntArray) -> IntArray:
    """Spread the low 10 bits of ``v`` two places apart (for a 30-bit 3-D Morton code)."""
    v = v & 0x3FF
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    return (v | (v << 2)) & 0x09249249


def _candidate_pairs(tri: FloatArray, leaf: int = 4, block: int = 1_000_000) -> IntArray:
    """Face pairs whose bounding boxes overlap, (k, 2) int, i < j.

    A bounding-volume hierarchy over the faces in Morton order of their box centres (leaves of
    ``leaf`` faces, each level pairing neighbours), walked against itself breadth first: every
    level keeps only the node pairs whose boxes overlap, so the work follows the overlapping
    pairs, whatever the faces' sizes. The same pairs as an R-tree self-join (libspatialindex)
    or a hash grid, about 5x faster than either on swept tubes and trees with long sliver faces.
    """
    lo = tri.min(axis=1)
    hi = tri.max(axis=1)
    n = len(tri)
    c = 0.5 * (lo + hi)
    span = np.maximum(c.max(axis=0) - c.min(axis=0), 1e-300)
    q = ((c - c.min(axis=0)) / span * 1023).astype(np.int64)
    order = np.argsort(
        _spread_bits(q[:, 0]) | (_spread_bits(q[:, 1]) << 1) | (_spread_bits(q[:, 2]) << 2), kind="stable"
    )
    n_leaf = -(-n // leaf)
    pad = n_leaf * leaf - n
    # Padding faces have empty boxes (lo = +inf, hi = -inf): they overlap nothing.
    lo_s = np.vstack([lo[order], np.full((pad, 3), np.inf)])
    hi_s = np.vstack([hi[order], np.full((pad, 3), -np.inf)])
    levels = [(lo_s.reshape(n_leaf, leaf, 3).min(axis=1), hi_s.reshape(n_leaf, leaf, 3).max(axis=1))]
    while len(levels[-1][0]) > 1:
        lv, hv = levels[-1]
        if len(lv) % 2:
            lv = np.vstack([lv, np.full((1, 3), np.inf)])
            hv = np.vstack([hv, np.full((1, 3), -np.inf)])
        levels.append((np.minimum(lv[0::2], lv[1::2]), np.maximum(hv[0::2], hv[1::2])))
    pi = np.zeros(1, np.int64)
    pj = np.zeros(1, np.int64)
    for k in range(len(levels) - 1, 0, -1):
        lv, hv = levels[k - 1]
        same = pi == pj
        s2, a2, b2 = 2 * pi[same], 2 * pi[~same], 2 * pj[~same]
        # A node with itself: its two children with themselves and each other; two nodes: the four.
        a = np.concatenate([s2, s2, s2 + 1, a2, a2, a2 + 1, a2 + 1])
        b = np.concatenate([s2, s2 + 1, s2 + 1, b2, b2 + 1, b2, b2 + 1])
        ok = (a < len(lv)) & (b < len(lv))
        a, b = a[ok], b[ok]
        over = lv[a] <= hv[b]
        over &= lv[b] <= hv[a]
        keep = over[:, 0] & over[:, 1] & over[:, 2]
        pi, pj = a[keep], b[keep]
    ui, vi = np.triu_indices(leaf, 1)  # faces of one leaf with each other
    gu, gv = (g.ravel() for g in np.meshgrid(np.arange(leaf), np.arange(leaf), indexing="ij"))
    lo_ax = [np.ascontiguousarray(lo_s[:, ax]) for ax in range(3)]
    hi_ax = [np.ascontiguousarray(hi_s[:, ax]) for ax in range(3)]
    out: list[IntArray] = []
    for k0 in range(0, len(pi), block):
        bi, bj = pi[k0 : k0 + block], pj[k0 : k0 + block]
        same = bi == bj
        fa = np.concatenate([(bi[same, None] * leaf + ui).ravel(), (bi[~same, None] * leaf + gu).ravel()])
        fb = np.concatenate([(bi[same, None] * leaf + vi).ravel(), (bj[~same, None] * leaf + gv).ravel()])
        for ax in range(3):  # one axis at a time, on what the axes before left
            la, ha, lb, hb = lo_ax[ax][fa], hi_ax[ax][fa], lo_ax[ax][fb], hi_ax[ax][fb]
            keep = (la <= hb) & (lb <= ha)
            fa, fb = fa[keep], fb[keep]
        fa, fb = order[fa], order[fb]
        out.append(np.column_stack([np.minimum(fa, fb), np.maximum(fa, fb)]))
    if not out:
        return np.zeros((0, 2), np.int64)
    return np.vstack(out)


def _crosses(d: FloatArray, eps: float) -> NDArray[np.bool_]:
    """Whether each triangle crosses a plane: signed vertex distances ``d`` (k, 3) on both sides."""
    # Column by column: numpy's reductions over a length-3 axis cost several times this.
    d0, d1, d2 = d[:, 0], d[:, 1], d[:, 2]
    return np.asarray(((d0 > eps) | (d1 > eps) | (d2 > eps)) & ((d0 < -eps) | (d1 < -eps) | (d2 < -eps)))


def _plane_interval(t: FloatArray, d: FloatArray, direction: FloatArray, eps: float) -> tuple[FloatArray, FloatArray]:
    """Where triangles ``t`` (k, 3, 3), each crossing a plane (signed vertex distances ``d`` (k, 3)),
    cut it: the interval [lo, hi] of the cut projected on ``direction`` (k, 3)."""
    pos = d > eps
    neg = d < -eps
    p = np.einsum("kij,kj->ki", t, direction)  # vertex projections
    lo = np.full(len(t), np.inf)
    hi = np.full(len(t), -np.inf)
    for a, b in ((0, 1), (1, 2), (2, 0)):
        cut = (pos[:, a] & neg[:, b]) | (neg[:, a] & pos[:, b])
        with np.errstate(divide="ignore", invalid="ignore"):  # NaN only where the edge is not cut
            s = d[:, a] / (d[:, a] - d[:, b])
            x = p[:, a] + s * (p[:, b] - p[:, a])
        lo = np.where(cut, np.minimum(lo, x), lo)
        hi = np.where(cut, np.maximum(hi, x), hi)
    for a in range(3):
        on = ~pos[:, a] & ~neg[:, a]
        lo = np.where(on, np.minimum(lo, p[:, a]), lo)
        hi = np.where(on, np.maximum(hi, p[:, a]), hi)
    return lo, hi


def self_intersections(
    vertices: FloatArray, faces: IntArray, *, limit: int = 1000, chunk: int = 2_000_000
) -> Intersections:
    """Face pairs of a mesh that cross each other (exact up to a length tolerance).

    Parameters
    ----------
    vertices : (n, 3) float, mm
    faces : (m, 3) int
    limit : int
        Stop after finding this many pairs (one is enough to refuse; a few locate the problem).
    chunk : int
        Candidate pairs tested at a time (bounds the memory).

    Returns
    -------
    Intersections
    """
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    tri = v[f]
    if len(tri) < 2:
        return Intersections(np.zeros((0, 2), np.int64), np.zeros((0, 3)), np.zeros(0))
    scale = float(np.ptp(v, axis=0).max()) or 1.0
    eps = 1e-9 * scale
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = np.linalg.norm(n, axis=1)
    good = nn > 1e-14 * scale * scale  # zero-area faces cannot be crossed
    n = n / np.maximum(nn, 1e-300)[:, None]
    c = np.einsum("ij,ij->i", n, tri[:, 0])
    cand = _candidate_pairs(tri)
    found_pairs: list[IntArray] = []
    found_pts: list[FloatArray] = []
    found_len: list[FloatArray] = []
    total = 0
    for k0 in range(0, len(cand), chunk):
        pr = cand[k0 : k0 + chunk]
        i, j = pr[:, 0], pr[:, 1]
        # Only pairs where each face crosses the other's plane can cross, and most candidates do
        # not: one plane test first, the other on what it leaves, the shared-vertex test last.
        d_j = np.einsum("kab,kb->ka", tri[j], n[i])  # T_j's vertices vs plane i
        d_j -= c[i][:, None]
        keep = _crosses(d_j, eps)
        pr, i, j, d_j = pr[keep], i[keep], j[keep], d_j[keep]
        d_i = np.einsum("kab,kb->ka", tri[i], n[j])
        d_i -= c[j][:, None]
        keep = _crosses(d_i, eps)
        pr, i, j, d_i, d_j = pr[keep], i[keep], j[keep], d_i[keep], d_j[keep]
        # Neighbours in the surface share a vertex; their contact is the surface itself.
        fi, fj = f[i], f[j]
        share = np.zeros(len(pr), bool)
        for a in range(3):
            for b in range(3):
                share |= fi[:, a] == fj[:, b]
        keep = ~share & good[i] & good[j]
        pr, i, j, d_i, d_j = pr[keep], i[keep], j[keep], d_i[keep], d_j[keep]
        if not len(pr):
            continue
        line = np.cross(n[i], n[j])
        ln = np.linalg.norm(line, axis=1)
        ok = ln > 1e-9  # not (nearly) coplanar
        line = line / np.maximum(ln, 1e-300)[:, None]
        lo_i, hi_i = _plane_interval(tri[i], d_i, line, eps)
        lo_j, hi_j = _plane_interval(tri[j], d_j, line, eps)
        over_lo = np.maximum(lo_i, lo_j)
        over_hi = np.minimum(hi_i, hi_j)
        hit = ok & (over_hi - over_lo > 1e3 * eps)
        if hit.any():
            hp = pr[hit]
            # A point on the crossing: the middle of the overlap on the planes' common line.
            a, b, u = n[hp[:, 0]], n[hp[:, 1]], line[hit]
            ca, cb = c[hp[:, 0]][:, None], c[hp[:, 1]][:, None]
            big = np.cross(a, b)
            x0 = (ca * np.cross(b, big) + cb * np.cross(big, a)) / np.einsum("ij,ij->i", big, big)[:, None]
            t = 0.5 * (over_lo[hit] + over_hi[hit]) - np.einsum("ij,ij->i", x0, u)
            mid = x0 + t[:, None] * u
            found_pairs.append(hp)
            found_pts.append(mid)
            found_len.append((over_hi - over_lo)[hit])
            total += len(hp)
            if total >= limit:
                break
    if not found_pairs:
        return Intersections(np.zeros((0, 2), np.int64), np.zeros((0, 3)), np.zeros(0))
    return Intersections(
        np.vstack(found_pairs)[:limit], np.vstack(found_pts)[:limit], np.concatenate(found_len)[:limit]
    )
