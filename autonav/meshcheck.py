"""Exact self-intersection test of a triangle mesh.

A lumen whose surface crosses itself has no well-defined inside, so it must be refused, but
only when that is certain: a voxel or volume comparison misfires on valid meshes at coarse
pitch. Here two triangles intersect when each one *crosses* the other's plane (vertices
strictly on both sides) and their two intersection intervals on the planes' common line
overlap by more than a length tolerance. Triangles that share a vertex are adjacent in the
surface and are not tested; touching (contact without crossing) and coplanar overlap are not
counted, so a refusal is never a rounding artefact.

Candidate pairs come from a hash grid of the triangles' bounding boxes, so the cost grows with
the number of faces and the local crowding, not with the lumen's size.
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


def _candidate_pairs(tri: FloatArray, max_pairs: int = 50_000_000) -> IntArray:
    """Face pairs whose bounding boxes overlap, (k, 2) int, i < j."""
    lo = tri.min(axis=1)
    hi = tri.max(axis=1)
    ext = (hi - lo).max(axis=1)
    # Cell about the size of a typical face: few faces per cell, few cells per face.
    cell = 2.0 * float(np.median(ext))
    span = float((hi.max(axis=0) - lo.min(axis=0)).max())
    cell = max(cell, span / 2048.0, 1e-12)
    c0 = np.floor((lo - lo.min(axis=0)) / cell).astype(np.int64)
    c1 = np.floor((hi - lo.min(axis=0)) / cell).astype(np.int64)
    n = c1 - c0 + 1
    cnt = n.prod(axis=1)
    if cnt.sum() > 16 * len(tri) + 100_000:
        # Long faces (a cylinder's sides) span thousands of cells: an R-tree handles them better.
        return _rtree_pairs(lo, hi)
    face = np.repeat(np.arange(len(tri)), cnt)
    start = np.cumsum(cnt) - cnt
    local = np.arange(len(face)) - np.repeat(start, cnt)
    nf = n[face]
    ix = c0[face, 0] + local % nf[:, 0]
    iy = c0[face, 1] + (local // nf[:, 0]) % nf[:, 1]
    iz = c0[face, 2] + local // (nf[:, 0] * nf[:, 1])
    dims = c1.max(axis=0) + 1
    key = (ix * dims[1] + iy) * dims[2] + iz
    order = np.argsort(key, kind="stable")
    key, face = key[order], face[order]
    bounds = np.flatnonzero(np.diff(key)) + 1
    starts = np.concatenate([[0], bounds])
    sizes = np.diff(np.concatenate([starts, [len(key)]]))
    raw = float(np.sum(sizes.astype(float) * (sizes - 1) / 2))
    if raw > 40.0 * len(tri) + 1e6:
        # Crowded cells (fans, slivers) make too many pairs to test: an R-tree again.
        return _rtree_pairs(lo, hi)
    base = lo.min(axis=0)
    out: list[IntArray] = []
    total = 0
    for s in np.unique(sizes[sizes > 1]):
        rows = starts[sizes == s]
        a, b = np.triu_indices(int(s), 1)
        fa = face[rows[:, None] + a[None]].ravel()
        fb = face[rows[:, None] + b[None]].ravel()
        here = np.repeat(key[rows], len(a))
        ok = np.all((lo[fa] <= hi[fb]) & (lo[fb] <= hi[fa]), axis=1)
        # Each overlapping pair shares several cells; keep it only in the cell holding the lower
        # corner of the two boxes' overlap, so no pair is emitted twice (no costly unique).
        corner = np.floor((np.maximum(lo[fa], lo[fb]) - base) / cell).astype(np.int64)
        ck = (corner[:, 0] * dims[1] + corner[:, 1]) * dims[2] + corner[:, 2]
        keep = ok & (ck == here)
        fa, fb = fa[keep], fb[keep]
        out.append(np.column_stack([np.minimum(fa, fb), np.maximum(fa, fb)]))
        total += len(fa)
        if total > max_pairs:
            break
    if not out:
        return np.zeros((0, 2), np.int64)
    return np.vstack(out)


def _rtree_pairs(lo: FloatArray, hi: FloatArray) -> IntArray:
    """Overlapping bounding-box pairs (k, 2), i < j, from a bulk-loaded R-tree (rtree, libspatialindex)."""
    import rtree

    prop = rtree.index.Property()
    prop.dimension = 3
    lo = np.ascontiguousarray(lo, np.float64)
    hi = np.ascontiguousarray(hi, np.float64)
    try:
        # Bulk load from arrays (libspatialindex >= 2.1): 20x faster than a Python stream of boxes.
        idx = rtree.index.Index((np.arange(len(lo), dtype=np.int64), lo, hi), properties=prop)
    except NotImplementedError:
        idx = rtree.index.Index(((i, (*lo[i], *hi[i]), None) for i in range(len(lo))), properties=prop)
    ids, counts = idx.intersection_v(lo, hi)
    src = np.repeat(np.arange(len(lo)), np.asarray(counts, np.int64))
    ids = np.asarray(ids, np.int64)
    keep = src < ids
    return np.column_stack([src[keep], ids[keep]])


def _plane_interval(
    t: FloatArray, d: FloatArray, direction: FloatArray, eps: float
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Where triangles ``t`` (k, 3, 3) cut a plane (signed vertex distances ``d`` (k, 3)).

    Returns the interval [lo, hi] of the cut projected on ``direction`` (k, 3), and whether the
    triangle crosses the plane (vertices strictly on both sides).
    """
    pos = d > eps
    neg = d < -eps
    crosses: NDArray[np.bool_] = np.asarray(pos.any(axis=1) & neg.any(axis=1))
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
    return lo, hi, crosses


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
        # Neighbours in the surface share a vertex; their contact is the surface itself.
        share = (f[i][:, :, None] == f[j][:, None, :]).any(axis=(1, 2))
        keep = ~share & good[i] & good[j]
        pr, i, j = pr[keep], i[keep], j[keep]
        if not len(pr):
            continue
        d_i = np.einsum("kab,kb->ka", tri[i], n[j]) - c[j][:, None]  # T_i's vertices vs plane j
        d_j = np.einsum("kab,kb->ka", tri[j], n[i]) - c[i][:, None]
        line = np.cross(n[i], n[j])
        ln = np.linalg.norm(line, axis=1)
        ok = ln > 1e-9  # not (nearly) coplanar
        line = line / np.maximum(ln, 1e-300)[:, None]
        lo_i, hi_i, cr_i = _plane_interval(tri[i], d_i, line, eps)
        lo_j, hi_j, cr_j = _plane_interval(tri[j], d_j, line, eps)
        over_lo = np.maximum(lo_i, lo_j)
        over_hi = np.minimum(hi_i, hi_j)
        hit = ok & cr_i & cr_j & (over_hi - over_lo > 1e3 * eps)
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
