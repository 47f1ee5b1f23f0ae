"""Centerline graph of a lumen: branches with the maximal-inscribed-sphere radius along them.

Method (chosen and measured against VMTK, see ``experiments/bench_centerline.py``):

1. close and orient the surface (cap open ends, take a block's inner shells, merge STL
   vertices, flip inward winding; every repair is reported);
2. voxelize by ray parity, 3-D thinning (Lee 1994, scikit-image) for the topology;
3. trace the voxel skeleton into branches between endpoints and junctions, prune terminal
   branches that reach fewer than 2.5 of their own radii beyond their junction's inscribed
   sphere (:func:`branch_significance`), contract junctions whose inscribed spheres overlap,
   and keep only as many independent cycles as the surface has handles (:func:`surface_genus`):
   a smaller cycle inside a joint becomes one junction, a longer one is cut at its narrowest;
4. refine every point off the voxel grid: gradient ascent of the exact wall distance
   (a k-d tree of dense wall samples) in the plane normal to the branch, which puts the
   point on the medial ridge; the radius is the wall distance there (the maximal
   inscribed sphere). Junction nodes are refined in 3-D (a local maximum of the distance).
   A branch on the flat ridge of a rectangular corridor is then centred between opposite walls,
   and a terminal branch that the refinement collapsed (a hair) is pruned.

All positions are mm in the twin frame (the mesh's own frame).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Protocol

import networkx as nx
import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy import ndimage, sparse

from autonav.errors import MeshError, SettingsError
from autonav.geometry import (
    WORK_VOXELS,
    CoarseWalls,
    LumenGeometry,
    LumenMesh,
    auto_pitch,
    inside_distance,
    lumen_geometry,
    prepare_lumen,
    surface_samples,
    wall_spacing,
    winding_number,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CenterlineSettings:
    """Settings of :func:`extract_centerline`.

    Attributes
    ----------
    pitch_mm : float or None
        Voxel edge, mm. None picks a fifth of the thinnest channel diameter (at most 1 mm), down
        to 1 / 3.2 of it where the box would hold over ``work_voxels``, coarser where the voxel
        caps need it.
    max_voxels : float
        Cap on the voxel count of the dense grid (the bounding box) when the pitch is picked
        automatically; the voxels inside the lumen are capped at 1.5e6 as well.
    work_voxels : float
        Box voxel count above which an automatic pitch coarsens from five toward 3.2 voxels
        across the thinnest channel (:func:`autonav.geometry.auto_pitch`).
    significance : float
        A terminal branch is kept when it reaches at least this many of its own radii beyond
        its junction's inscribed sphere (:func:`branch_significance`); medial-axis hairs into
        corners score 1.4-2.2 (measured on the standard suite), a dead end that sticks out
        three radii past the corridor's wall about 2.9.
    junction_merge_factor : float
        Two junctions closer than this x the sum of their inscribed-sphere radii (the spheres
        overlap) are contracted into one junction.
    spacing_mm : float or None
        Point spacing of the output polylines, mm (default: the pitch, at most 0.5 mm).
    refine_iterations : int
        Gradient-ascent steps of the sub-voxel ridge refinement (0 disables it).
    align_flat : bool
        Extract a flat lumen that does not lie in the x-y plane (a phantom exported y-up, or
        tilted) in a frame where it does (:func:`slab_rotation`), so that it is read as a flat
        phantom; the graph and ``geometry`` are in the mesh's own frame either way.
    """

    pitch_mm: float | None = None
    max_voxels: float = 6e6
    work_voxels: float = WORK_VOXELS
    significance: float = 2.5
    junction_merge_factor: float = 1.0
    spacing_mm: float | None = None
    refine_iterations: int = 40
    align_flat: bool = True

    def __post_init__(self) -> None:
        if self.pitch_mm is not None and not (0 < self.pitch_mm < 50):
            raise SettingsError(f"pitch_mm must be in (0, 50) mm, got {self.pitch_mm}")
        if self.max_voxels < 1e4 or self.work_voxels < 1e4:
            raise SettingsError(f"max_voxels and work_voxels must be >= 1e4, got {self.max_voxels}, {self.work_voxels}")
        if self.significance < 0 or self.junction_merge_factor < 0:
            raise SettingsError("significance and junction_merge_factor must be non-negative")
        if self.spacing_mm is not None and self.spacing_mm <= 0:
            raise SettingsError(f"spacing_mm must be positive, got {self.spacing_mm}")
        if self.refine_iterations < 0:
            raise SettingsError("refine_iterations must be >= 0")


@dataclass(frozen=True)
class CenterlineGraph:
    """The lumen's centerline graph.

    Attributes
    ----------
    graph : networkx.MultiGraph
        Nodes are endpoints and junctions with ``position_mm`` (3,), ``radius_mm``,
        ``kind`` ("end" | "junction" | "loop") and ``open_end`` (bool). Edges are branches
        with ``points_mm`` (n, 3) (first point at node ``u``), ``radius_mm`` (n,),
        ``length_mm`` and ``min_radius_mm``.
    components : int
        Number of disconnected lumens.
    repairs : tuple of str
        Mesh repairs applied before extraction.
    pitch_mm : float
        Voxel pitch used.
    seconds : float
        Wall time of the extraction.
    geometry : LumenGeometry
        The lumen's voxel mask and distance fields (for planning on the same lumen), in the
        mesh's frame. Where the lumen was extracted in another frame (:func:`slab_rotation`)
        and no geometry was passed in, it is built on first use, outside ``seconds``.
    """

    graph: nx.MultiGraph
    components: int
    repairs: tuple[str, ...]
    pitch_mm: float
    seconds: float
    geometry_source: LumenGeometry | Callable[[], LumenGeometry] = field(repr=False)

    @cached_property
    def geometry(self) -> LumenGeometry:
        """The lumen's geometry (see the class's attributes)."""
        src = self.geometry_source
        return src if isinstance(src, LumenGeometry) else src()

    @property
    def endpoints(self) -> list[int]:
        return [n for n, d in self.graph.nodes(data=True) if d["kind"] == "end"]

    @property
    def junctions(self) -> list[int]:
        return [n for n, d in self.graph.nodes(data=True) if d["kind"] == "junction"]

    def all_points(self) -> tuple[FloatArray, FloatArray]:
        """Every polyline point and its radius: (n, 3) mm, (n,) mm."""
        pts = [d["points_mm"] for _, _, d in self.graph.edges(data=True)]
        rad = [d["radius_mm"] for _, _, d in self.graph.edges(data=True)]
        if not pts:
            return np.zeros((0, 3)), np.zeros(0)
        return np.vstack(pts), np.concatenate(rad)

    def to_json(self) -> dict[str, Any]:
        """The shape ``autonav centerline --json`` prints."""
        nodes = [
            {
                "id": int(n),
                "position_mm": np.round(d["position_mm"], 4).tolist(),
                "radius_mm": round(float(d["radius_mm"]), 4),
                "degree": int(self.graph.degree(n)),
                "kind": d["kind"],
                "open_end": bool(d["open_end"]),
            }
            for n, d in self.graph.nodes(data=True)
        ]
        edges = [
            {
                "u": int(u),
                "v": int(v),
                "length_mm": round(float(d["length_mm"]), 4),
                "min_radius_mm": round(float(d["min_radius_mm"]), 4),
                "points_mm": np.round(d["points_mm"], 4).tolist(),
                "radius_mm": np.round(d["radius_mm"], 4).tolist(),
            }
            for u, v, d in self.graph.edges(data=True)
        ]
        return {
            "nodes": nodes,
            "edges": edges,
            "components": self.components,
            "repairs": list(self.repairs),
            "pitch_mm": self.pitch_mm,
            "seconds": round(self.seconds, 4),
        }


# ----------------------------------------------------------------------------- skeleton

_OFFSETS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])


def _skeleton(mask: NDArray[np.bool_], edt: FloatArray) -> NDArray[np.bool_]:
    """Curve skeleton of a voxel mask: 3-D thinning plus recovery of lost branches.

    Lee's thinning can erase a whole dead-end branch whose width is an even number
    of voxels (scikit-image #3757). Every part of the lumen that the skeleton's
    inscribed balls leave uncovered, by more than its own depth, gets a path to the
    skeleton: a minimum-cost path through the voxels with cost 1/depth^2 (TEASAR-like).
    """
    from skimage.morphology import skeletonize

    sk = skeletonize(mask).astype(bool)
    lab, n = ndimage.label(mask, structure=np.ones((3, 3, 3)))
    for c in range(1, n + 1):
        if not (sk & (lab == c)).any():
            sk[np.unravel_index(np.argmax(np.where(lab == c, edt, -1)), mask.shape)] = True
    cover = _BallCover(mask, edt, np.argwhere(sk))
    for _ in range(8):
        new = _recover_lost_branches(mask, edt, sk, cover)
        if not len(new):
            break
        cover.add(new)
    return sk


class _BallCover:
    """How far each inside voxel lies outside the skeleton's inscribed balls, in voxels.

    ``excess`` is (distance - ball radius) to the nearest voxel of the thinned skeleton, lowered
    by any added voxel (among its 8 nearest) whose ball comes closer; ``r_near`` is the thinned
    skeleton's ball radius there, the scale a lost part is judged by. Both taken afresh from the
    nearest voxel after each pass, a shallow voxel added by the recovery made its neighbours look
    more lost, and each pass grew hairs for the next. Now the excess only falls and the scale stays,
    so the lost part only shrinks, and a pass updates it from the new voxels alone.
    """

    def __init__(self, mask: NDArray[np.bool_], edt: FloatArray, sk_idx: NDArray[np.int64]) -> None:
        from scipy.spatial import cKDTree

        self.edt = edt
        self.inside = np.argwhere(mask)
        tree = cKDTree(sk_idx)
        _, j1 = tree.query(self.inside)
        self.r_near = edt[tuple(sk_idx[j1].T)]
        # From the thinned skeleton, a thin curve, the nearest voxel's ball is the one that counts.
        self.excess = np.linalg.norm(self.inside - sk_idx[j1], axis=1) - self.r_near

    def add(self, new_idx: NDArray[np.int64]) -> None:
        """Take skeleton voxels ``new_idx`` (m, 3) into the cover."""
        from scipy.spatial import cKDTree

        # Voxels at or under 2 voxels of excess are never lost, and the excess only falls.
        rows = np.flatnonzero(self.excess > 2.0)
        if not len(rows) or not len(new_idx):
            return
        k = min(8, len(new_idx))
        d_k, j_k = cKDTree(new_idx).query(self.inside[rows], k=k)
        d_k, j_k = d_k.reshape(len(rows), k), j_k.reshape(len(rows), k)
        r_k = self.edt[tuple(new_idx[j_k.ravel()].T)].reshape(j_k.shape)
        ex_k = d_k - r_k
        best = np.argmin(ex_k, axis=1)
        self.excess[rows] = np.minimum(self.excess[rows], ex_k[np.arange(len(rows)), best])

    def lost(
        self, shape: tuple[int, ...]
    ) -> tuple[NDArray[np.bool_], NDArray[np.float32], NDArray[np.float32], tuple[slice, ...]]:
        """Lost voxels (outside the balls by more than max(2, 0.75 r)) and their excess and r.

        Returns (lost, excess, r_near, box) on the full grid; excess and r_near are set only
        where lost, and ``box`` bounds the lost voxels (empty slices when there are none).
        """
        rows = np.flatnonzero(self.excess > np.maximum(2.0, 0.75 * self.r_near))
        ijk = self.inside[rows]
        at = tuple(ijk.T)
        lost = np.zeros(shape, bool)
        lost[at] = True
        excess = np.zeros(shape, np.float32)
        r_near = np.zeros(shape, np.float32)
        excess[at] = self.excess[rows]
        r_near[at] = self.r_near[rows]
        if not len(rows):
            return lost, excess, r_near, tuple(slice(0, 0) for _ in shape)
        lo, hi = ijk.min(axis=0), ijk.max(axis=0) + 1
        return lost, excess, r_near, tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))


class _SideWalls:
    """Nearest side-wall sample in the x-y plane (for centring in flat channels)."""

    def __init__(self, mesh: trimesh.Trimesh, spacing: float) -> None:
        from scipy.spatial import cKDTree

        pts, fi = surface_samples(mesh, spacing, return_faces=True)
        side = np.abs(mesh.face_normals[fi][:, 2]) < 0.5
        self.xy = pts[side][:, :2]
        self.tree = cKDTree(self.xy)

    def nearest_wall(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        d, i = self.tree.query(p[:, :2])
        q = np.column_stack([self.xy[i], p[:, 2]])
        return d, q


class _AlongZ:
    """Wall distance restricted to moves along z (floor/ceiling centring)."""

    def __init__(self, geo: LumenGeometry) -> None:
        self.geo = geo

    def nearest_wall(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        d, q = self.geo.nearest_wall(p)
        q = q.copy()
        q[:, :2] = p[:, :2]  # only the vertical component of the gradient moves the point
        return d, q


def _is_flat(depth: FloatArray, proj: NDArray[np.bool_]) -> bool:
    """True for a 2-D phantom: thin channels in the x-y plane, much wider than deep.

    Compares, along the footprint's 2-D skeleton, the 3-D depth of each column with the
    in-plane depth of the footprint (``proj``, (nx, ny) bool): about 1 for round or square
    channels, small for flat ones.
    """
    from skimage.morphology import skeletonize

    d2 = inside_distance(proj)
    sk2 = skeletonize(proj)
    if not sk2.any():
        return False
    ratio = depth.max(axis=2)[sk2] / np.maximum(d2[sk2], 1e-9)
    return bool(np.median(ratio) < 0.7)


def _skeleton_flat(mask: NDArray[np.bool_], depth: FloatArray, proj: NDArray[np.bool_]) -> NDArray[np.bool_] | None:
    """Skeleton of a flat phantom from its x-y footprint (one channel layer along z).

    A thin flat channel's medial surface is a sheet that 3-D thinning leaves as a comb of
    hairs; the footprint's 2-D skeleton is the curve wanted. Each pixel is put at the depth
    maximum of its column. Returns None when the footprint's columns hold several layers.
    """
    from skimage.morphology import skeletonize

    # Several runs of inside voxels in one column of the footprint: not a single layer.
    runs = (np.diff(mask.astype(np.int8), axis=2) == 1).sum(axis=2) + mask[:, :, 0]
    if runs[proj].max(initial=0) > 1:
        return None
    sk2 = skeletonize(proj)
    k = np.argmax(np.where(mask, depth, -1), axis=2)
    sk = np.zeros_like(mask)
    i, j = np.nonzero(sk2)
    sk[i, j, k[i, j]] = True
    return sk


def _recover_lost_branches(
    mask: NDArray[np.bool_], edt: FloatArray, sk: NDArray[np.bool_], cover: _BallCover
) -> NDArray[np.int64]:
    """Add to ``sk`` a path from each lost branch to the skeleton; returns the voxels added (m, 3)."""
    # A lost branch sticks out of the skeleton's balls by more than its own radius.
    lost, excess, r_near, crop = cover.lost(mask.shape)
    if not lost[crop].any():
        return np.zeros((0, 3), np.int64)
    # Labelled within the lost voxels' bounding box (the same labels, in the same raster order, as
    # on the whole grid, whose passes were most of the recovery's time in a large sparse box).
    lab = np.zeros(mask.shape, np.int32)
    lab_c, n = ndimage.label(lost[crop], structure=np.ones((3, 3, 3)))
    lab[crop] = lab_c
    sizes = np.bincount(lab_c.ravel(), minlength=n + 1)
    boxes = [
        None
        if b is None
        else tuple(slice(s_.start + c_.start, s_.stop + c_.start) for s_, c_ in zip(b, crop, strict=True))
        for b in ndimage.find_objects(lab_c)
    ]
    added: list[NDArray[np.int64]] = []
    for c in range(1, n + 1):
        box = boxes[c - 1]
        if box is None or sizes[c] < 8:
            continue
        # Each component is handled inside its bounding box: a full-grid pass per component
        # made a blob with hundreds of small lost pockets take a minute.
        comp_b = lab[box] == c
        edt_b = edt[box]
        e_max = float(edt_b[comp_b].max())
        r_max = float(r_near[box][comp_b].max())
        # A corner pocket is no branch: a lost branch holds axis voxels as deep as its neighbours.
        if e_max < 0.5 * r_max:
            continue
        # Tip: the deepest-axis voxel farthest outside the skeleton's balls.
        deep = comp_b & (edt_b >= 0.8 * e_max)
        tip_b = np.unravel_index(np.argmax(np.where(deep, excess[box], -np.inf)), comp_b.shape)
        tip = tuple(int(t) + int(s_.start) for t, s_ in zip(tip_b, box, strict=True))
        # Search region: the lost part grown until it touches the skeleton. The lost part ends
        # where it comes within r + max(2, 0.75 r) of the skeleton, so grow by more than that.
        grow = int(np.ceil(2.0 * r_max + 4))
        sl = tuple(slice(max(0, int(s_.start) - grow), int(s_.stop) + grow) for s_ in box)
        # Only voxels within ``grow`` of the lost part: the bounding box of a long diagonal branch
        # is mostly other lumen, and the path search's memory grows with its voxel count.
        near = inside_distance(lab[sl] != c) <= grow
        sub_mask = mask[sl] & near
        sub_sk = sk[sl] & near
        if not sub_sk.any():
            continue
        path = _cheapest_path(
            sub_mask, edt[sl], tuple(int(t - s_.start) for t, s_ in zip(tip, sl, strict=True)), sub_sk
        )
        if path is None:
            continue
        off = np.array([s_.start for s_ in sl])
        pts = path + off
        sk[tuple(pts.T)] = True
        added.append(pts)
    return np.vstack(added) if added else np.zeros((0, 3), np.int64)


def _cheapest_path(
    mask: NDArray[np.bool_], edt: FloatArray, start: tuple[int, ...], targets: NDArray[np.bool_]
) -> NDArray[np.int64] | None:
    """Least-cost 26-connected voxel path from ``start`` to the nearest ``targets`` voxel, (k, 3).

    A step costs its length times the mean of its two voxels' 1/depth^2. scikit-image's
    minimum-cost-path search (Dijkstra on the grid, stopping at the first target reached) with
    the same weights as a sparse-graph Dijkstra over the whole region, at a fraction of its time
    and memory.
    """
    from skimage.graph import MCP_Geometric

    if not mask[start]:
        return None
    ends = np.argwhere(targets & mask)
    if not len(ends):
        return None
    cost = np.where(mask, 1.0 / np.maximum(edt, 1e-3) ** 2, np.inf)
    mcp = MCP_Geometric(cost, fully_connected=True)
    cum, _ = mcp.find_costs([start], ends=[tuple(e) for e in ends], find_all_ends=False)
    reached = np.isfinite(cum[tuple(ends.T)])
    if not reached.any():
        return None
    end = tuple(int(v) for v in ends[np.flatnonzero(reached)[0]])
    return np.asarray(mcp.traceback(end), np.int64)


def _neighbour_pairs(
    idx: NDArray[np.int64], lin: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:
    """All 26-neighbour pairs (i, j) among voxels ``idx`` (lin: voxel -> index or -1) and their step lengths."""
    shape = np.array(lin.shape)
    rows, cols, steps = [], [], []
    for off in _OFFSETS:
        nb = idx + off
        ok = np.all((nb >= 0) & (nb < shape), axis=1)
        j = np.full(len(idx), -1)
        j[ok] = lin[tuple(nb[ok].T)]
        good = j >= 0
        rows.append(np.nonzero(good)[0])
        cols.append(j[good])
        steps.append(np.full(int(good.sum()), float(np.linalg.norm(off))))
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(steps)


def _voxel_graph(sk: NDArray[np.bool_]) -> tuple[NDArray[np.int64], sparse.csr_matrix]:
    """Skeleton voxel coordinates (n, 3) and their 26-neighbour adjacency."""
    idx = np.argwhere(sk)
    lin = np.full(sk.shape, -1, np.int64)
    lin[tuple(idx.T)] = np.arange(len(idx))
    r, c, _ = _neighbour_pairs(idx, lin)
    adj = sparse.csr_matrix((np.ones(len(r), np.int8), (r, c)), shape=(len(idx), len(idx)))
    return idx, adj


def _thin_adjacency(idx: NDArray[np.int64], adj: sparse.csr_matrix) -> sparse.csr_matrix:
    """Drop diagonal links that short-cut a face/edge path, so lines have degree 2."""
    a = adj.tocoo()
    d = np.abs(idx[a.row] - idx[a.col]).sum(axis=1)
    # An edge of L1 length > 1 is redundant when both ends share a neighbour at L1 distance 1.
    face = sparse.csr_matrix((np.ones(int((d == 1).sum()), np.int8), (a.row[d == 1], a.col[d == 1])), shape=adj.shape)
    keep = np.ones(len(a.row), bool)
    for lvl in (2, 3):
        sel = np.nonzero(d == lvl)[0]
        if not len(sel):
            continue
        closer = sparse.csr_matrix(
            (np.ones(int((d < lvl).sum()), np.int8), (a.row[d < lvl], a.col[d < lvl])), shape=adj.shape
        )
        # Shared neighbour reachable with smaller steps on both sides.
        common = np.asarray(closer[a.row[sel]].multiply(closer[a.col[sel]]).sum(axis=1)).ravel()
        keep[sel[common > 0]] = False
    del face
    return sparse.csr_matrix((np.ones(int(keep.sum()), np.int8), (a.row[keep], a.col[keep])), shape=adj.shape)


def _trace(
    idx: NDArray[np.int64], adj: sparse.csr_matrix
) -> tuple[list[NDArray[np.int64]], list[list[int]], NDArray[np.int64]]:
    """Split the voxel skeleton into node clusters and branches.

    Returns
    -------
    clusters : list of (k,) int
        Voxel indices of each node (endpoint, junction cluster, or a loop anchor).
    branches : list of list of int
        Voxel index paths; each starts and ends on a cluster voxel.
    cluster_of : (n,) int
        Cluster id per voxel, -1 for line voxels.
    """
    deg = np.asarray(adj.sum(axis=1)).ravel()
    is_node = deg != 2
    cluster_of = np.full(len(idx), -1, np.int64)
    node_ids = np.nonzero(is_node)[0]
    clusters: list[NDArray[np.int64]] = []
    if len(node_ids):
        sub = adj[node_ids][:, node_ids]
        n_c, lab = sparse.csgraph.connected_components(sub, directed=False)
        for c in range(n_c):
            members = node_ids[lab == c]
            cluster_of[members] = len(clusters)
            clusters.append(members)
    visited = np.zeros(len(idx), bool)
    visited[node_ids] = True
    branches: list[list[int]] = []
    indptr, indices = adj.indptr, adj.indices

    def walk(prev: int, cur: int) -> list[int]:
        path = [prev, cur]
        while cluster_of[cur] < 0:
            visited[cur] = True
            nxt = [
                n
                for n in indices[indptr[cur] : indptr[cur + 1]]
                if n != prev and (not visited[n] or cluster_of[n] >= 0)
            ]
            if not nxt:
                break
            # Prefer a node voxel, else the line continues.
            nn = next((n for n in nxt if cluster_of[n] >= 0), nxt[0])
            prev, cur = cur, int(nn)
            path.append(cur)
        return path

    seen_pairs: set[tuple[int, int]] = set()
    for c, members in enumerate(clusters):
        for m in members:
            for n in indices[indptr[m] : indptr[m + 1]]:
                n = int(n)
                if cluster_of[n] == c:
                    continue
                if cluster_of[n] >= 0:
                    # Two clusters touching directly: a zero-length branch.
                    key = (min(int(m), n), max(int(m), n))
                    if key not in seen_pairs:
                        seen_pairs.add(key)
                        branches.append([int(m), n])
                    continue
                if visited[n]:
                    continue
                branches.append(walk(int(m), n))
    # Closed loops with no node at all (a torus): anchor one voxel as a node.
    for start in np.nonzero(~visited)[0]:
        if visited[start]:
            continue
        cluster_of[start] = len(clusters)
        clusters.append(np.array([start]))
        visited[start] = True
        nbs = indices[indptr[start] : indptr[start + 1]]
        if len(nbs):
            branches.append(walk(int(start), int(nbs[0])))
    return clusters, branches, cluster_of


# ----------------------------------------------------------------------------- refinement


def _resample(points: FloatArray, spacing: float) -> FloatArray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return points[[0, -1]] if len(points) > 1 else points
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0, s[-1], n)
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(3)])


def _smooth(points: FloatArray, passes: int) -> FloatArray:
    p = points.copy()
    for _ in range(passes):
        p[1:-1] = 0.25 * p[:-2] + 0.5 * p[1:-1] + 0.25 * p[2:]
    return p


def _tangents(points: FloatArray) -> FloatArray:
    t = np.gradient(points, axis=0) if len(points) > 1 else np.zeros_like(points)
    n = np.linalg.norm(t, axis=1, keepdims=True)
    return t / np.maximum(n, 1e-12)


class _WallField(Protocol):
    def nearest_wall(self, p: FloatArray) -> tuple[FloatArray, FloatArray]: ...


def _ridge_ascent(
    geo: _WallField,
    pts: FloatArray,
    tangents: FloatArray | None,
    step0: float,
    iters: int,
    inside: Callable[[FloatArray], FloatArray] | None = None,
) -> FloatArray:
    """Move points uphill on the wall-distance field, in the normal plane when tangents are given.

    Each point keeps its own step, halved when a step does not increase the distance;
    points whose step fell below 1e-2 of the first step stop (a 0.005-voxel move). The distance is unsigned, so
    with ``inside`` (signed distance, positive inside) a step that would leave the lumen is
    refused: a point that starts near a wall must not climb away from it on the outside.
    """
    p = pts.copy()
    if iters == 0 or len(p) == 0:
        return p
    alpha = np.full(len(p), step0)
    coarse = getattr(geo, "coarse_walls", None)
    if isinstance(coarse, CoarseWalls):
        # Deep points ask thinned wall samples (their distance within 0.5 %), each point one level
        # throughout so that its steps compare like with like.
        level = coarse.level_for(np.asarray(geo.sdf(p)))  # type: ignore[attr-defined]

        def near(x: FloatArray, at: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
            return coarse.nearest(x, level[at])

    else:

        def near(x: FloatArray, at: NDArray[np.int64]) -> tuple[FloatArray, FloatArray]:
            return geo.nearest_wall(x)

    active = np.arange(len(p))
    d, q = near(p, active)
    for _ in range(iters):
        g = p[active] - q[active]
        g /= np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)
        if tangents is not None:
            t = tangents[active]
            g -= np.einsum("ij,ij->i", g, t)[:, None] * t
        trial = p[active] + alpha[active, None] * g
        d2, q2 = near(trial, active)
        better = d2 > d[active]
        if inside is not None:
            better &= inside(trial) > 0
        ib = active[better]
        p[ib], d[ib], q[ib] = trial[better], d2[better], q2[better]
        alpha[active[~better]] *= 0.5
        active = active[alpha[active] > 1e-2 * step0]
        if len(active) == 0:
            break
    return p


def _climb_inscribed(geo: LumenGeometry, pts: FloatArray, max_moves: int = 16) -> FloatArray:
    """Move each point to the deepest voxel centre inside its own inscribed ball, while that is much deeper.

    A junction's voxel cluster can sit on the ridge of a branch that leads into the joint, where
    the exact-distance ascent (one nearest wall point a step) zigzags across the ridge and stalls
    short of the joint's largest inscribed sphere (a side branch's joint at a 1 mm pitch stopped
    1.8 mm off the trunk's axis). A move needs a centre at least 1.25x as deep, and stays within a
    voxel of the current ball, so the point climbs within its joint and never jumps to another
    lumen part.

    Parameters
    ----------
    geo : LumenGeometry
    pts : (n, 3) float, mm, twin frame

    Returns
    -------
    (n, 3) float, mm
    """
    out = np.array(pts, float)
    values = np.asarray(geo.sdf.values_mm)
    shape = np.array(values.shape)
    for i in range(len(out)):
        p = out[i]
        depth = float(geo.sdf(p[None])[0])
        for _ in range(max_moves):
            r = depth + geo.pitch_mm  # the ball and a voxel: the centres are a voxel apart
            c = (p - geo.origin_mm) / geo.pitch_mm
            lo = np.clip(np.floor(c - r / geo.pitch_mm).astype(int), 0, shape - 1)
            hi = np.clip(np.ceil(c + r / geo.pitch_mm).astype(int) + 1, 1, shape)
            block = values[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
            ijk = np.stack(np.meshgrid(*(np.arange(a, b) for a, b in zip(lo, hi, strict=True)), indexing="ij"), -1)
            centres = geo.origin_mm + ijk.reshape(-1, 3) * geo.pitch_mm
            dist = np.linalg.norm(centres - p, axis=1)
            v = np.where(dist <= r, block.ravel(), -np.inf)
            # Along a plateau (a tube's axis) the field's noise must not drag the point: the
            # nearest of the centres about as deep as the deepest, and only for a clear gain.
            k = int(np.argmin(np.where(v >= v.max() - 0.05 * geo.pitch_mm, dist, np.inf)))
            # Only a clear gain: a joint where a trunk narrows into its branches is a little
            # shallower than the trunk behind it (branch-v1's: 2.76 against 3.0 mm), and moving
            # it there would run its branches' first points along the trunk; a cluster stalled
            # on a branch's ridge sits far below the joint's sphere (1.97 against 3.0 mm).
            if v[k] <= max(1.25 * depth, depth + 0.1 * geo.pitch_mm):
                break
            p, depth = centres[k], float(v[k])
        out[i] = p
    return out


def _wall_hit(geo: LumenGeometry, p: FloatArray, e: FloatArray, max_mm: FloatArray) -> FloatArray:
    """Distance from points p (n, 3) along unit directions e (n, 3) to the wall, mm; inf beyond ``max_mm``.

    Marches the signed-distance field in steps of the local clearance (sphere tracing), then
    bisects the last step; exact to the SDF's accuracy near the wall.
    """
    t = np.zeros(len(p))
    hit = np.full(len(p), np.inf)
    active = np.arange(len(p))
    for _ in range(64):
        q = p[active] + t[active, None] * e[active]
        dist = geo.sdf(q)
        out = dist <= 0.05 * geo.pitch_mm
        if out.any():
            a = active[out]
            lo, hi = np.maximum(t[a] - 0.25 * geo.pitch_mm, 0.0), t[a]
            for _ in range(8):
                mid = 0.5 * (lo + hi)
                inside = geo.sdf(p[a] + mid[:, None] * e[a]) > 0
                lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
            hit[a] = 0.5 * (lo + hi)
        active = active[~out]
        if not len(active):
            break
        t[active] += np.maximum(dist[~out], 0.25 * geo.pitch_mm)
        active = active[t[active] <= max_mm[active]]
    return hit


def _centre_between_walls(
    geo: LumenGeometry, p: FloatArray, tangents: FloatArray, branches: list[tuple[int, int]] | None = None
) -> FloatArray:
    """Move points to the midpoint between opposite walls along two axes of their normal plane.

    The wall distance is flat along the long side of a rectangular corridor (its medial axis
    is a segment there, not a point), so the ridge ascent stops anywhere on it; the midpoints
    between the walls, taken horizontally and then vertically in the normal plane, are the
    corridor's centre, and also the centre of a round tube. An axis is left alone where a wall
    is farther than 1.6 local radii (a junction or an opening beside the point).

    Parameters
    ----------
    geo : LumenGeometry
    p : (n, 3) float, mm, twin frame
        Points of one or more branches, each branch's points in order along it.
    tangents : (n, 3) float
        Unit tangents at the points.
    branches : list of (start, stop), optional
        Row ranges of ``p`` that are one branch each (default: all of ``p`` is one). The wall
        hits of all branches are cast together; whether and how a branch moves is its own.

    Returns
    -------
    (n, 3) float, mm
    """
    if len(p) == 0:
        return p
    spans = [(0, len(p))] if branches is None else [(a, b) for a, b in branches if b > a]
    out = p.copy()
    r = geo.wall_distance(out)
    z = np.array([0.0, 0.0, 1.0])
    e1 = np.cross(tangents, z)
    bad = np.linalg.norm(e1, axis=1) < 1e-6
    e1[bad] = np.cross(tangents[bad], [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(tangents, e1)
    e2 /= np.maximum(np.linalg.norm(e2, axis=1, keepdims=True), 1e-12)
    for e in (e1, e2):
        cap = 1.6 * r + geo.pitch_mm
        a = _wall_hit(geo, out, e, cap)
        b = _wall_hit(geo, out, -e, cap)
        with np.errstate(invalid="ignore"):
            shift_all = 0.5 * (a - b)
        move = np.zeros_like(out)
        for lo, hi in spans:
            shift, rb, ob = shift_all[lo:hi], r[lo:hi], out[lo:hi]
            ok = np.isfinite(shift)
            # A branch whose points sit on a flat ridge (a rectangular corridor) is off centre by a
            # share of its radius along the whole branch; in a round or square channel the shifts
            # are the trilinear field's noise, and the exact-distance ascent is the better estimate.
            if not ok.any() or np.median(np.abs(shift[ok])) <= 0.02 * float(np.median(rb)):
                continue
            mv = np.where(ok, shift, 0.0)[:, None] * e[lo:hi]
            # The offset along a flat ridge varies slowly; per-point wall hits are noisy at the
            # voxel scale, so the moves are smoothed along the branch first (binomial passes
            # spanning about a radius).
            if len(ob) > 2:
                step = float(np.median(np.linalg.norm(np.diff(ob, axis=0), axis=1)))
                span = float(np.median(rb)) / max(step, 1e-6)
                for _ in range(int(np.clip(span**2, 1, 50))):
                    mv[1:-1] = 0.25 * mv[:-2] + 0.5 * mv[1:-1] + 0.25 * mv[2:]
            move[lo:hi] = mv
        moving = np.flatnonzero(np.any(move != 0.0, axis=1))
        if not len(moving):
            continue
        # Only along a ridge: there the wall distance stays as it is (a flat ridge is a segment of
        # the medial axis), while a move off the axis of a round or square channel loses its own
        # length of it (the shift there is the trilinear field's noise, the ascent the better
        # estimate).
        size = np.linalg.norm(move[moving], axis=1)
        along = geo.wall_distance(out[moving] + move[moving]) >= r[moving] - 0.5 * size
        out[moving[along]] += move[moving[along]]
        r[moving] = geo.wall_distance(out[moving])
    return out


# ----------------------------------------------------------------------------- graph surgery


def _polyline_length(p: FloatArray) -> float:
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def _oriented(data: dict[str, Any], u: int, first: int) -> FloatArray:
    pts = data["points_mm"]
    return pts if data["u0"] == first else pts[::-1]


def _merge_degree2(g: nx.MultiGraph) -> None:
    """Join the two branches meeting at every degree-2 junction node."""
    changed = True
    while changed:
        changed = False
        for n in list(g.nodes):
            if g.nodes[n]["kind"] == "loop" or g.degree(n) != 2:
                continue
            inc = list(g.edges(n, keys=True, data=True))
            if len(inc) != 2 or any(u == v for u, v, _, _ in inc):
                continue
            (_, a, ka, da), (_, b, kb, db) = inc
            pa = _oriented(da, n, a)  # from a to n
            pb = _oriented(db, n, n)  # from n to b
            pts = np.vstack([pa, pb[1:]])
            g.remove_node(n)
            g.add_edge(a, b, points_mm=pts, u0=a)
            changed = True
            break


RadiusFn = Callable[[FloatArray], FloatArray]


def branch_significance(
    points_mm: FloatArray, junction_mm: FloatArray, junction_radius_mm: float, radius: RadiusFn
) -> float:
    """How far a terminal branch reaches beyond its junction's inscribed sphere, in its own radii.

    The reach is how far the branch's inscribed balls extend past the junction's ball,
    ``max(|p - J| + r(p)) - R_J``; the branch's own radius is ``r`` where its axis leaves the
    junction's ball. A real dead end (even a short one in a thin channel) reaches several of its
    radii; a hair of the medial axis into a corner or an end wall's edge reaches about
    0.4 R_J with a radius of about 0.3 R_J there (ratio about 1.4 in a square section, up to
    2.2 into a cube's corner at a coarse pitch), whatever the scale.

    Parameters
    ----------
    points_mm : (n, 3) float, mm, from the junction to the end
    junction_mm : (3,) float, mm
    junction_radius_mm : float, mm
    radius : callable, (n, 3) mm -> (n,) mm; the lumen radius (wall distance) at points
    """
    if len(points_mm) < 2 or junction_radius_mm <= 0:
        return float("inf")
    r = np.maximum(radius(points_mm), 0.0)
    dist = np.linalg.norm(points_mm - junction_mm, axis=1)
    reach = float(np.max(dist + r)) - junction_radius_mm
    outside = dist >= junction_radius_mm
    r_exit = float(r[int(np.argmax(outside))]) if outside.any() else float(r[-1])
    return reach / max(r_exit, 0.05 * junction_radius_mm)


def _prune_spurs(g: nx.MultiGraph, significance: float, radius: RadiusFn) -> int:
    """Remove terminal branches that do not reach ``significance`` own radii beyond their junction.

    The least significant spur goes first and the graph is re-merged after each removal, so
    where a hair and a real end share a junction the hair goes and the end grows by the merge.
    """
    removed = 0
    # A spur's significance depends only on its polyline and its junction: kept between rounds
    # (a merge replaces the polyline object, so an edge that changed is computed afresh). The
    # cache holds the polyline itself, so its id cannot be reused while the entry lives.
    cache: dict[tuple[int, int, int], tuple[object, int, float, tuple[float, ...], float]] = {}
    while True:
        best: tuple[float, int, int, int, int] | None = None
        deg = dict(g.degree())
        for u, v, k, d in g.edges(keys=True, data=True):
            if u == v:
                continue
            du, dv = deg[u], deg[v]
            if (du == 1) == (dv == 1):
                continue
            end, junc = (u, v) if du == 1 else (v, u)
            if deg[junc] < 3:
                continue
            jr = float(g.nodes[junc]["radius_mm"])
            jp = tuple(float(x) for x in g.nodes[junc]["position_mm"])
            hit = cache.get((end, junc, k))
            if hit is not None and hit[0] is d["points_mm"] and hit[1] == d["u0"] and hit[2:4] == (jr, jp):
                sig = hit[4]
            else:
                pts = _oriented(d, junc, junc)
                sig = branch_significance(pts, g.nodes[junc]["position_mm"], jr, radius)
                cache[(end, junc, k)] = (d["points_mm"], d["u0"], jr, jp, sig)
            if sig < significance and (best is None or sig < best[0]):
                best = (sig, u, v, k, end)
        if best is None:
            return removed
        _, u, v, k, end = best
        g.remove_edge(u, v, k)
        g.remove_node(end)
        removed += 1
        _merge_degree2(g)


def _contract_junctions(g: nx.MultiGraph, factor: float) -> int:
    merged = 0
    changed = True
    while changed:
        changed = False
        for u, v, k, d in list(g.edges(keys=True, data=True)):
            if u == v or g.degree(u) < 3 or g.degree(v) < 3:
                continue
            # One junction when the two inscribed spheres (nearly) overlap: branches that leave
            # a joint at a small angle split the medial axis into a chain of close branch points.
            reach = factor * (g.nodes[u]["radius_mm"] + g.nodes[v]["radius_mm"])
            gap = float(np.linalg.norm(g.nodes[u]["position_mm"] - g.nodes[v]["position_mm"]))
            if gap <= reach and _polyline_length(d["points_mm"]) <= 1.5 * reach:
                g.remove_edge(u, v, k)
                # Re-attach v's branches to u; their polylines get u's position later.
                for _, w, _, dw in list(g.edges(v, keys=True, data=True)):
                    pts = _oriented(dw, v, v)
                    g.add_edge(u, u if w == v else w, points_mm=pts, u0=u)
                wu, wv = g.nodes[u]["weight"], g.nodes[v]["weight"]
                g.nodes[u]["position_mm"] = (wu * g.nodes[u]["position_mm"] + wv * g.nodes[v]["position_mm"]) / (
                    wu + wv
                )
                g.nodes[u]["weight"] = wu + wv
                g.nodes[u]["radius_mm"] = max(g.nodes[u]["radius_mm"], g.nodes[v]["radius_mm"])
                g.remove_node(v)
                merged += 1
                changed = True
                break
    # Contraction turns the small cycles between branch points of one joint into self-loops
    # that stay inside the joint; a real loop (a braided corridor) reaches far beyond it.
    for u, _, k, d in list(g.edges(keys=True, data=True)):
        if (
            u == _
            and np.max(np.linalg.norm(d["points_mm"] - g.nodes[u]["position_mm"], axis=1))
            <= 3 * g.nodes[u]["radius_mm"]
        ):
            g.remove_edge(u, u, k)
    return merged


def surface_genus(mesh: trimesh.Trimesh) -> int | None:
    """Number of independent loops (handles) of the solid a closed surface bounds, or None.

    A solid bounded by closed surfaces of genus g_i has sum(g_i) independent loops, and so has
    any curve skeleton that keeps its topology; each shell's genus follows from its Euler
    characteristic, V - E + F = 2 - 2 g. None when the surface is not a closed 2-manifold once
    coincident vertices are merged (an edge not shared by exactly two faces): no count is trusted.
    """
    v = np.asarray(mesh.vertices, float)
    f = np.asarray(mesh.faces, np.int64)
    if len(f) == 0:
        return None
    # Row-wise np.unique sorts structured rows: one int64 key per vertex and per edge is
    # 3x faster (the whole function 0.30 -> 0.10 s on an 81k-face tube), with the same groups.
    # (+ 0.0 makes -0.0 the same bytes as 0.0)
    vv = np.ascontiguousarray(v + 0.0).view(np.dtype((np.void, v.dtype.itemsize * 3))).ravel()
    _, inv = np.unique(vv, return_inverse=True)
    f = inv.reshape(-1)[f]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    if np.any(e[:, 0] == e[:, 1]):
        return None
    key = e[:, 0] * (int(f.max()) + 1) + e[:, 1]
    ue, eid, cnt = np.unique(key, return_inverse=True, return_counts=True)
    if np.any(cnt != 2):
        return None
    n_v = len(np.unique(f))
    # Shells: faces joined through shared edges.
    eid = eid.reshape(-1)
    face = np.tile(np.arange(len(f)), 3)
    order = np.argsort(eid, kind="stable")
    pairs = face[order].reshape(-1, 2)
    adj = sparse.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(f), len(f)))
    shells, _ = sparse.csgraph.connected_components(adj, directed=False)
    chi = n_v - len(ue) + len(f)
    twice = 2 * shells - chi
    if twice < 0 or twice % 2:
        return None
    return int(twice // 2)


def _split_edge(g: nx.MultiGraph, u: int, v: int, k: int, i: int, node: int, radius_mm: float) -> None:
    """Split edge (u, v, k) at its polyline's point ``i`` (not an end) by a new junction ``node``
    whose inscribed radius is ``radius_mm``."""
    d = g.edges[u, v, k]
    pts = d["points_mm"]
    first, other = (u, v) if d["u0"] == u else (v, u)
    g.remove_edge(u, v, k)
    g.add_node(node, position_mm=pts[i].copy(), radius_mm=radius_mm, kind="junction", weight=1.0, open_end=False)
    g.add_edge(first, node, points_mm=pts[: i + 1], u0=first)
    g.add_edge(node, other, points_mm=pts[i:], u0=node)


def _inside_path(geo: LumenGeometry, a: FloatArray, b: FloatArray) -> FloatArray | None:
    """A polyline from ``a`` to ``b`` (mm) inside the lumen by the exact inside test, or None.

    The straight segment, sampled at a quarter voxel; a sample outside moves to the deepest
    inside point (exact wall distance) of a disc of one voxel around it in the plane normal to
    the segment, since the voxel centres of a channel thinner than the pitch lie off its axis
    by up to half a voxel. The result, sampled once more between its points, must be inside.
    """
    mesh, pitch = geo.lumen.mesh, geo.pitch_mm
    length = float(np.linalg.norm(b - a))
    if length < 1e-9:
        return None
    n = max(3, int(np.ceil(length / (0.25 * pitch))) + 1)
    seg = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
    out = np.flatnonzero(winding_number(mesh, seg) <= 0.5)
    if len(out):
        from autonav.control.magnetics import perpendicular_basis

        e1, e2 = perpendicular_basis((b - a) / length)
        ang = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
        ring = np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2
        offs = np.vstack([np.zeros(3)] + [f * pitch * ring for f in (0.25, 0.5, 0.75, 1.0)])
        cand = seg[out][:, None, :] + offs[None]
        flat = cand.reshape(-1, 3)
        ok = (winding_number(mesh, flat) > 0.5).reshape(len(out), len(offs))
        if not ok.any(axis=1).all():
            return None
        depth = np.where(ok, geo.wall_distance(flat).reshape(ok.shape), -np.inf)
        seg[out] = cand[np.arange(len(out)), np.argmax(depth, axis=1)]
    mid = 0.5 * (seg[1:] + seg[:-1])
    return seg if bool(np.all(winding_number(mesh, mid) > 0.5)) else None


def _bridge_components(g: nx.MultiGraph, geo: LumenGeometry, max_tries: int = 64) -> int:
    """Join skeleton pieces that one closed shell of the surface holds together; returns the joins made.

    A channel thinner than the voxel pitch somewhere along it (a Murray tree's twig at the box
    cap's pitch) falls apart in the voxels, and its far part became a piece of its own: a lumen
    of one shell has one connected centerline. Each extra piece, smallest first, is joined to
    the rest by the shortest path between their points that the exact inside test (the winding
    number) keeps inside the lumen all along (:func:`_inside_path`); a piece with none stays as
    it is. At most ``max_tries`` pieces are tried (a mesh that voxelizes to specks).
    """
    from scipy.spatial import cKDTree

    if nx.number_connected_components(g) <= 1:
        return 0
    shells = geo.lumen.mesh.body_count
    joins = 0
    tried: set[int] = set()
    for _ in range(max_tries):
        comps = sorted(nx.connected_components(g), key=len)
        if len(comps) <= shells:
            break
        comp = next((c for c in comps if min(c) not in tried), None)
        if comp is None:  # every piece tried since the last join
            break
        tried.add(min(comp))
        # Every point of the graph: nodes (edge -1) and the edges' inner points (node -1).
        nodes = list(g.nodes)
        edges = list(g.edges(keys=True))
        inner = [g.edges[e]["points_mm"][1:-1] for e in edges]
        pos = np.vstack([np.array([g.nodes[n]["position_mm"] for n in nodes]).reshape(-1, 3), *inner])
        node_of = np.concatenate([np.array(nodes, np.int64), np.full(sum(len(x) for x in inner), -1)])
        edge_of = np.concatenate([np.full(len(nodes), -1), np.repeat(np.arange(len(edges)), [len(x) for x in inner])])
        index_on = np.concatenate([np.full(len(nodes), -1), *[np.arange(1, len(x) + 1) for x in inner]]).astype(int)
        mine = np.concatenate(
            [[n in comp for n in nodes], np.repeat([e[0] in comp for e in edges], [len(x) for x in inner])]
        )
        own, rest = np.flatnonzero(mine), np.flatnonzero(~mine)
        if not len(rest) or not len(own):
            break
        dist, j = cKDTree(pos[rest]).query(pos[own], k=min(4, len(rest)))
        dist, j = dist.reshape(len(own), -1), j.reshape(len(own), -1)  # (n,) when there is one
        for flat in np.argsort(dist, axis=None)[:8]:
            a, b = int(own[flat // dist.shape[1]]), int(rest[j.flat[flat]])
            seg = _inside_path(geo, pos[a], pos[b])
            if seg is None:
                continue
            ends = []
            for q in (a, b):
                n = int(node_of[q])
                if n < 0:
                    n = max(g.nodes) + 1
                    eu, ev, ek = edges[int(edge_of[q])]
                    _split_edge(g, eu, ev, ek, int(index_on[q]), n, float(geo.sdf(pos[q][None])[0]))
                ends.append(n)
            g.add_edge(ends[0], ends[1], points_mm=seg, u0=ends[0])
            joins += 1
            tried.clear()
            break
    return joins


def _cycle_rank(g: nx.MultiGraph) -> int:
    return int(g.number_of_edges() - g.number_of_nodes() + nx.number_connected_components(g))


def _shortest_cycle(g: nx.MultiGraph) -> list[tuple[int, int, int]]:
    """Edges (u, v, key) of the shortest cycle of a multigraph (by polyline length)."""
    best: tuple[float, list[tuple[int, int, int]]] = (float("inf"), [])
    simple = nx.Graph()
    for u, v, k, d in g.edges(keys=True, data=True):
        length = _polyline_length(d["points_mm"])
        if u == v:
            if length < best[0]:
                best = (length, [(u, v, k)])
            continue
        if simple.has_edge(u, v):
            other = simple[u][v]
            # Two branches joining the same pair of nodes are a cycle of their own.
            if other["length"] + length < best[0]:
                best = (other["length"] + length, [(u, v, other["key"]), (u, v, k)])
            if length >= other["length"]:
                continue
        simple.add_edge(u, v, length=length, key=k)
    for cyc in nx.minimum_cycle_basis(simple, weight="length"):
        sub = simple.subgraph(cyc)
        try:
            loop = nx.find_cycle(sub)
        except nx.NetworkXNoCycle:
            continue
        length = sum(simple[a][b]["length"] for a, b in loop)
        if length < best[0]:
            best = (length, [(a, b, simple[a][b]["key"]) for a, b in loop])
    return best[1]


def _into_joint(
    joint: FloatArray, r_joint: float, branch: FloatArray, ring: list[FloatArray], radius: RadiusFn
) -> FloatArray:
    """A branch's polyline (from its old node) re-attached to a contracted joint's node at ``joint``.

    Straight from the node to the branch's first point from which that segment keeps clear of
    the wall (half the smaller of the two radii), looked for within three joint radii; the
    points before it led to a node that is gone. Where every such segment leaves the lumen (a
    thin branch that bends away where it joins), along the joint's own skeleton: the cycle's
    polyline ``ring`` (each from the branch's old node) that passes closest to the node.
    """
    d = np.linalg.norm(branch - joint, axis=1)
    r = radius(branch)
    r0 = float(radius(joint[None])[0])
    t = np.linspace(0.0, 1.0, 12)[:, None]
    for i in np.nonzero(d <= 3.0 * r_joint)[0]:
        seg = joint + t * (branch[i] - joint)
        if float(np.min(radius(seg))) >= 0.5 * min(float(r[i]), r0):
            return np.vstack([joint, branch[max(int(i), 1) :]])
    best: FloatArray | None = None
    for p in ring:
        j = int(np.argmin(np.linalg.norm(p - joint, axis=1)))
        if np.linalg.norm(p[j] - joint) <= 0.5 * r_joint and (best is None or j < len(best)):
            best = p[: j + 1][::-1]
    if best is not None:
        return np.vstack([joint, best[1:], branch[1:]]) if len(best) > 1 else np.vstack([joint, branch[1:]])
    return np.vstack([joint, branch[1:]])


def _joint_point(
    g: nx.MultiGraph,
    nodes: list[int],
    cyc: list[tuple[int, int, int]],
    cand: FloatArray,
    r_joint: float,
    radius: RadiusFn,
) -> FloatArray:
    """Where a contracted joint's node goes: among the candidate points at least half as deep as
    the deepest, the deepest from which straight segments to its branches' points about two
    joint radii out keep half the thinnest branch's radius from the wall, else the one whose
    segments keep farthest from it."""
    rc = radius(cand)
    cand = cand[rc >= 0.5 * float(rc.max())]
    inner = {(u, v, k) for u, v, k in cyc}
    far = []
    for n in nodes:
        for u, v, k, d in g.edges(n, keys=True, data=True):
            if (u, v, k) in inner or (v, u, k) in inner or (u in nodes and v in nodes):
                continue
            p = _oriented(d, n, n)
            s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
            far.append(p[min(int(np.searchsorted(s, 2.0 * r_joint)), len(p) - 1)])
    if not far or len(cand) == 1:
        return np.asarray(cand[int(np.argmax(radius(cand)))], float)
    t = np.linspace(0.0, 1.0, 12)
    f = np.array(far)
    # segments (candidate, branch, sample) -> the least clearance per candidate
    seg = cand[:, None, None, :] + t[None, None, :, None] * (f[None, :, None, :] - cand[:, None, None, :])
    clear = radius(seg.reshape(-1, 3)).reshape(len(cand), len(f), len(t)).min(axis=(1, 2))
    # The deepest candidate whose segments keep half the thinnest branch's radius; the joint's
    # ball (and so its branches' significance) is then its widest. Else the clearest one.
    need = 0.5 * float(np.min(radius(f)))
    deep_first = np.argsort(-radius(cand), kind="stable")
    ok = deep_first[clear[deep_first] >= need]
    return np.asarray(cand[int(ok[0]) if len(ok) else int(np.argmax(clear))], float)


def _reduce_cycles(g: nx.MultiGraph, loops: int, radius: RadiusFn) -> int:
    """Remove the skeleton's cycles beyond the lumen's own ``loops`` (its surface's genus).

    Thinning keeps the mask's topology, but the branches it adds back and the close branch
    points where several pieces leave one joint make small cycles that no handle of the lumen
    explains. The shortest cycle goes first: one that stays within three of its nodes' radii of
    its centre is a joint, and its nodes are contracted into one junction; a longer one is cut
    at its narrowest branch (two channels that the voxel grid fused). Returns the cycles removed.
    """
    removed = 0
    while _cycle_rank(g) > loops:
        cyc = _shortest_cycle(g)
        if not cyc:
            break
        nodes = sorted({n for u, v, _ in cyc for n in (u, v)})
        pos = np.array([g.nodes[n]["position_mm"] for n in nodes])
        w = np.array([g.nodes[n].get("weight", 1.0) for n in nodes])
        centre = (w[:, None] * pos).sum(axis=0) / w.sum()
        r_max = max(float(g.nodes[n]["radius_mm"]) for n in nodes)
        pts = np.vstack([g.edges[u, v, k]["points_mm"] for u, v, k in cyc])
        if float(np.max(np.linalg.norm(pts - centre, axis=1))) <= 3.0 * r_max:
            # The joint's node: its deepest point that reaches its branches in straight segments
            # clear of the wall (the centroid of a bent cycle can lie in the wall).
            deep = _joint_point(g, nodes, cyc, np.vstack([pos, centre[None], pts]), r_max, radius)
            keep = nodes[0]
            ring = {n: [_oriented(g.edges[e], n, n) for e in cyc if n in e[:2] and e[0] != e[1]] for n in nodes}
            for u, v, k in cyc:
                g.remove_edge(u, v, k)
            for n in nodes:
                for _, x, k, d in list(g.edges(n, keys=True, data=True)):
                    if x in nodes and (n == keep or x == keep):
                        continue  # a chord of the joint: left for the next round
                    p = _into_joint(deep, r_max, _oriented(d, n, n), ring[n], radius)
                    g.remove_edge(n, x, k)
                    g.add_edge(keep, keep if x in nodes else x, points_mm=p, u0=keep)
                if n != keep:
                    g.remove_node(n)
            g.nodes[keep].update(position_mm=deep, radius_mm=r_max, weight=float(w.sum()), kind="junction")
        else:
            narrow = min(cyc, key=lambda e: float(np.min(radius(g.edges[e]["points_mm"]))))
            g.remove_edge(*narrow)
        removed += 1
        _merge_degree2(g)
    return removed


def _trim_tips(g: nx.MultiGraph, radius: RadiusFn, max_slope: float = 0.5) -> None:
    """Cut branch tips where the radius grows faster than ``max_slope`` per mm inward.

    Near a closed end the skeleton runs into the end wall or one of its corners with
    dr/ds close to 1; a real branch (even a steep cone) has a much smaller slope. So a
    branch ends where its medial axis does, about one radius before a closed end. In a flat
    phantom ``radius`` is the in-plane half-width: its 3-D radius stops growing half a depth
    from the end wall, where a tip turned into a corner of the end is still in the corner.
    """
    for u, v, _k, d in g.edges(keys=True, data=True):
        if u == v:
            continue
        pts = d["points_mm"]
        for node in (u, v):
            if g.degree(node) != 1:
                continue
            starts_here = (d["u0"] == u) == (node == u)
            p = pts if starts_here else pts[::-1]
            m = min(len(p), 400)
            if m < 4:
                continue
            r = radius(p[:m])
            s_mm = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p[:m], axis=0), axis=1))])
            # The steepest rise from each point to any point up to ``window`` (and at least two
            # points) further in: one flat or backward step (a tip that curls at the voxel
            # scale) does not end the tip.
            window = 3.0 * float(np.median(np.diff(s_mm)))
            slope = np.full(m - 1, -np.inf)
            for k in range(1, m):
                ahead = s_mm[k:] - s_mm[: m - k]
                ok = (ahead <= window + 1e-9) | (k <= 2)
                if not ok.any():
                    break
                rise = (r[k:] - r[: m - k]) / np.maximum(ahead, 1e-9)
                slope[: m - k] = np.where(ok, np.maximum(slope[: m - k], rise), slope[: m - k])
            # The tip runs while the radius keeps rising (at least half ``max_slope`` on that
            # window, with one point's exception: the very tip in a corner rises slowly); it
            # ends where the rise above ``max_slope`` per mm is greatest overall, so a few steps
            # under it (voxel noise in a corner) do not end it early.
            rising = slope >= 0.5 * max_slope
            flat2 = ~rising[:-1] & ~rising[1:]
            n_tip = int(np.argmax(flat2)) if flat2.any() else m - 1
            gain = r[: n_tip + 1] - max_slope * s_mm[: n_tip + 1]
            cut = min(int(np.argmax(gain)), len(p) - 2)
            if cut:
                p = p[cut:]
                pts = p if starts_here else p[::-1]
        d["points_mm"] = pts
    for u, v, _k, d in g.edges(keys=True, data=True):
        first, last = (u, v) if d["u0"] == u else (v, u)
        for node, q in ((first, d["points_mm"][0]), (last, d["points_mm"][-1])):
            if g.degree(node) == 1:
                g.nodes[node]["position_mm"] = q


def _radius_fn(geo: LumenGeometry, flat: bool) -> RadiusFn:
    """Lumen radius at points, mm: the wall distance, or in a flat phantom the in-plane half-width.

    A flat channel's inscribed sphere is set by its depth, but its branches and corner hairs
    scale with its width, so significance there is judged in the footprint's plane.
    """
    if not flat:
        return lambda p: np.asarray(geo.sdf(p))
    d2 = inside_distance(geo.footprint, geo.pitch_mm) - 0.5 * geo.pitch_mm

    def r2(p: FloatArray) -> FloatArray:
        q = (np.atleast_2d(p)[:, :2] - geo.origin_mm[:2]) / geo.pitch_mm
        return np.asarray(ndimage.map_coordinates(d2, q.T, order=1, mode="nearest"))

    return r2


# ----------------------------------------------------------------------------- public API


def extract_centerline(
    mesh: trimesh.Trimesh | LumenMesh,
    settings: CenterlineSettings | None = None,
    *,
    geometry: LumenGeometry | None = None,
) -> CenterlineGraph:
    """Extract the centerline graph of a lumen.

    Parameters
    ----------
    mesh : trimesh.Trimesh or LumenMesh
        Lumen surface, phantom block with a cavity, or open vessel surface, mm.
        A ``LumenMesh`` (already repaired, e.g. ``world.lumen``) is used as is.
    settings : CenterlineSettings, optional
    geometry : LumenGeometry, optional
        The lumen's geometry already built with the default pitch (``world.geometry``); reused
        instead of voxelizing again when it is of this lumen and the settings ask for no other pitch.

    Returns
    -------
    CenterlineGraph

    Raises
    ------
    NonWatertightMeshError, SelfIntersectingMeshError, MeshError
        When the mesh cannot be closed or has no inside.
    """
    s = settings or CenterlineSettings()
    t0 = time.perf_counter()
    lumen = mesh if isinstance(mesh, LumenMesh) else prepare_lumen(mesh)
    rot = slab_rotation(lumen.mesh) if s.align_flat else None
    if rot is None:
        return _extract(lumen, s, geometry, t0)
    # A flat lumen out of the x-y plane: extracted where it lies in it, then turned back. The
    # geometry handed on (for planning) is the lumen's own, in its frame.
    turned = LumenMesh(
        trimesh.Trimesh(np.asarray(lumen.mesh.vertices) @ rot.T, np.asarray(lumen.mesh.faces), process=False),
        lumen.repairs,
        np.asarray(lumen.open_ends_mm, float).reshape(-1, 3) @ rot.T,
        lumen.source,
    )
    cl = _extract(turned, s, None, t0)
    g = cl.graph
    for n in g.nodes:
        g.nodes[n]["position_mm"] = np.asarray(g.nodes[n]["position_mm"]) @ rot
    for _u, _v, d in g.edges(data=True):
        pts = np.ascontiguousarray(d["points_mm"] @ rot)
        pts.setflags(write=False)
        d["points_mm"] = pts
    # Built when first asked for (planning), not for a centerline alone.
    src: LumenGeometry | Callable[[], LumenGeometry] = functools.partial(_geometry, lumen, s, None)
    if geometry is not None and _reusable(geometry, lumen, s):
        src = geometry
    return CenterlineGraph(
        graph=g,
        components=cl.components,
        repairs=cl.repairs,
        pitch_mm=cl.pitch_mm,
        seconds=time.perf_counter() - t0,
        geometry_source=src,
    )


def _reusable(geometry: LumenGeometry | None, lumen: LumenMesh, s: CenterlineSettings) -> bool:
    """Whether ``geometry`` is the lumen's at the pitch ``s`` picks (built by ``lumen_geometry(lumen)``)."""
    return (
        geometry is not None
        and geometry.lumen is lumen
        and s.pitch_mm is None
        and s.max_voxels == CenterlineSettings().max_voxels
        and s.work_voxels == CenterlineSettings().work_voxels
    )


def _geometry(lumen: LumenMesh, s: CenterlineSettings, geometry: LumenGeometry | None) -> LumenGeometry:
    """The lumen's geometry at the pitch ``s`` picks: ``geometry`` where it is that one, else built."""
    if geometry is not None and _reusable(geometry, lumen, s):
        return geometry
    return lumen_geometry(
        lumen,
        s.pitch_mm or auto_pitch(lumen.mesh, s.max_voxels, open_ends_mm=lumen.open_ends_mm, work_voxels=s.work_voxels),
    )


def slab_rotation(mesh: trimesh.Trimesh, max_thickness: float = 0.5) -> FloatArray | None:
    """A rotation that lays a flat lumen in the x-y plane, or None where it lies there or is not flat.

    The lumen is flat (a slab) when its extent along its axis of largest inertia is at most
    ``max_thickness`` times its extent along the middle one and at most two channels deep: twice
    ``4 V / A`` (a round tube's diameter, twice a wide flat channel's depth). So a flat phantom
    of one layer or two is turned, a 3-D tree or a coil is not. It already lies in the x-y plane
    when its z extent is within 2 % of that thickness, as a phantom built in the plane does, so
    such a lumen is never turned. A slab whose normal is a coordinate axis (a phantom exported
    y-up) is turned by an exact permutation of the axes; any other by its inertia axes, then in
    its plane so that most of its side walls run along x and y.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        Closed lumen surface, mm.
    max_thickness : float
        Largest thickness of a slab against its middle extent.

    Returns
    -------
    (3, 3) float or None
        ``R`` with ``p_turned = R @ p`` (so ``points @ R.T`` turns rows, ``turned @ R`` turns back).
    """
    v = np.asarray(mesh.vertices, float)
    if len(v) < 4:
        return None
    with np.errstate(all="ignore"):
        axes = np.asarray(mesh.principal_inertia_vectors, float)  # rows, ascending moments
    if not np.all(np.isfinite(axes)) or abs(abs(float(np.linalg.det(axes))) - 1.0) > 1e-6:
        return None
    ext = np.ptp(v @ axes.T, axis=0)
    normal, mid = axes[2], float(np.sort(ext[:2])[0])
    thick = float(ext[2])
    channel = 4.0 * abs(float(mesh.volume)) / max(float(mesh.area), 1e-300)
    if not (thick <= max_thickness * mid and thick <= 2.0 * channel) or float(np.ptp(v[:, 2])) <= 1.02 * thick:
        return None
    k = int(np.argmax(np.abs(normal)))
    if abs(normal[k]) > 1.0 - 1e-9:
        # Normal along x or y: a cyclic permutation taking that axis to z (right-handed).
        order = {0: (1, 2, 0), 1: (2, 0, 1)}[k]
        return np.eye(3)[list(order)]
    r = np.vstack([axes[0], axes[1], normal])
    if np.linalg.det(r) < 0:
        r[1] = -r[1]
    # Turned in the plane so that its side walls run along the grid where most of them are at
    # right angles (a maze, a serpentine): the mean direction of four times the walls' in-plane
    # angles, weighted by area (a voxelized oblique wall leaves the flat skeleton's tips in corners).
    fn = np.asarray(mesh.face_normals, float) @ r.T
    w = np.asarray(mesh.area_faces, float) * (np.abs(fn[:, 2]) < 0.5)
    a = 4.0 * np.arctan2(fn[:, 1], fn[:, 0])
    c, s_ = float(np.sum(w * np.cos(a))), float(np.sum(w * np.sin(a)))
    if math.hypot(c, s_) > 0.25 * float(np.sum(w)) > 0.0:
        phi = 0.25 * math.atan2(s_, c)
        turn = np.array([[math.cos(phi), math.sin(phi), 0.0], [-math.sin(phi), math.cos(phi), 0.0], [0.0, 0.0, 1.0]])
        r = turn @ r
    return r


def _extract(lumen: LumenMesh, s: CenterlineSettings, geometry: LumenGeometry | None, t0: float) -> CenterlineGraph:
    """:func:`extract_centerline` in the lumen's own frame."""
    geo = _geometry(lumen, s, geometry)
    pitch = geo.pitch_mm
    spacing = s.spacing_mm or wall_spacing(pitch)
    # Depth in voxels, from the SDF (inside it is the EDT, corrected near the wall).
    depth = np.where(geo.mask, np.asarray(geo.sdf.values_mm) / pitch + 0.5, 0.0)
    proj = geo.footprint
    flat = _is_flat(depth, proj)
    sk = _skeleton_flat(np.asarray(geo.mask), depth, proj) if flat else None
    side = _SideWalls(lumen.mesh, wall_spacing(pitch)) if sk is not None else None
    if sk is None:
        sk = _skeleton(np.asarray(geo.mask), depth)
    idx, adj = _voxel_graph(sk)
    if len(idx) == 0:
        raise MeshError(f"{lumen.source}: the lumen is too thin for a {pitch:.3f} mm voxel grid")
    adj = _thin_adjacency(idx, adj)
    clusters, branches, cluster_of = _trace(idx, adj)
    xyz = geo.origin_mm + idx * pitch
    edt_r = geo.sdf(xyz)

    g = nx.MultiGraph()
    deg = np.asarray(adj.sum(axis=1)).ravel()
    for c, members in enumerate(clusters):
        kind = (
            "loop"
            if len(members) == 1 and deg[members[0]] == 2
            else ("end" if len(members) == 1 and deg[members[0]] <= 1 else "junction")
        )
        g.add_node(
            c,
            position_mm=xyz[members].mean(axis=0),
            radius_mm=float(edt_r[members].max()),
            kind=kind,
            weight=float(len(members)),
            open_end=False,
        )
    for path in branches:
        a, b = int(cluster_of[path[0]]), int(cluster_of[path[-1]])
        if b < 0:  # dangling trace (should not happen); attach as a new end
            b = g.number_of_nodes() + 10_000
            g.add_node(
                b, position_mm=xyz[path[-1]], radius_mm=float(edt_r[path[-1]]), kind="end", weight=1.0, open_end=False
            )
        if a == b and len(path) <= 3:
            continue
        g.add_edge(a, b, points_mm=xyz[path], u0=a)
    # Isolated single voxels (a component that thinned to one point) stay as end nodes, joined
    # to the rest where the surface is one shell.
    _bridge_components(g, geo)
    radius = _radius_fn(geo, flat)
    if flat:  # judge a flat phantom's junctions by their in-plane radius too
        for n in g.nodes:
            g.nodes[n]["radius_mm"] = float(radius(g.nodes[n]["position_mm"][None])[0])
    _prune_spurs(g, s.significance, radius)
    _contract_junctions(g, s.junction_merge_factor)
    _prune_spurs(g, s.significance, radius)
    _merge_degree2(g)
    loops = surface_genus(lumen.mesh)
    if loops is not None and _reduce_cycles(g, loops, radius):
        _prune_spurs(g, s.significance, radius)
        _merge_degree2(g)

    # Classify and refine node positions.
    for n, d in g.nodes(data=True):
        dg = g.degree(n)
        d["kind"] = "end" if dg <= 1 else ("junction" if dg >= 3 else ("loop" if d["kind"] == "loop" else "junction"))
    junc = [n for n in g.nodes if g.nodes[n]["kind"] == "junction"]
    if junc:
        jp = np.array([g.nodes[n]["position_mm"] for n in junc])
        if s.refine_iterations:
            jp = _climb_inscribed(geo, jp)
        jp = _ridge_ascent(geo, jp, None, 0.5 * pitch, s.refine_iterations, inside=geo.sdf)
        for n, p in zip(junc, jp, strict=True):
            g.nodes[n]["position_mm"] = p

    # Resample, smooth and refine every branch; pin ends to node positions. The refinement moves
    # each point on its own, so the free points of all branches are refined together (one k-d
    # tree query and one field lookup per step for all of them, not one per branch).
    work: list[tuple[dict[str, Any], FloatArray, FloatArray, NDArray[np.bool_]]] = []
    for u, v, _k, d in list(g.edges(keys=True, data=True)):
        pts = _oriented(d, u, u).astype(float)
        pu, pv = g.nodes[u]["position_mm"], g.nodes[v]["position_mm"]
        if g.nodes[u]["kind"] == "junction":
            pts = np.vstack([pu, pts[1:]])
        if g.nodes[v]["kind"] == "junction":
            pts = np.vstack([pts[:-1], pv])
        pts = _resample(pts, spacing)
        if len(pts) > 4:
            inner = _smooth(pts, passes=max(1, int(round(2 * pitch / spacing))))
            pts = np.vstack([pts[0], inner[1:-1], pts[-1]])
        tang = _tangents(pts)
        free = np.ones(len(pts), bool)
        free[0] = g.nodes[u]["kind"] != "junction"
        free[-1] = g.nodes[v]["kind"] != "junction"
        d["u0"] = u
        work.append((d, pts, tang, free))
    if work:
        fp = np.vstack([w[1][w[3]] for w in work])
        ft = np.vstack([w[2][w[3]] for w in work])
        stops = np.cumsum([int(w[3].sum()) for w in work])
        spans = list(zip(np.concatenate([[0], stops[:-1]]).tolist(), stops.tolist(), strict=True))
        if side is not None:
            # Flat channel: centre between the side walls in the x-y plane, then between floor and ceiling.
            fp = _ridge_ascent(side, fp, ft, 0.5 * pitch, s.refine_iterations, inside=geo.sdf)
            fp = _ridge_ascent(_AlongZ(geo), fp, None, 0.5 * pitch, s.refine_iterations, inside=geo.sdf)
        else:
            fp = _ridge_ascent(geo, fp, ft, 0.5 * pitch, s.refine_iterations, inside=geo.sdf)
            fp = _centre_between_walls(geo, fp, ft, spans)
        for (d, pts, _tang, free), (lo, hi) in zip(work, spans, strict=True):
            pts[free] = fp[lo:hi]
            d["points_mm"] = pts
    # End nodes sit where their branch ends.
    for u, v, _k, d in g.edges(keys=True, data=True):
        for node, p in ((u, d["points_mm"][0]), (v, d["points_mm"][-1])):
            if g.nodes[node]["kind"] != "junction":
                g.nodes[node]["position_mm"] = p

    _trim_tips(g, radius if flat else geo.wall_distance)
    # A hair that survived the voxel-level pruning collapses in the refinement (to a radius or
    # less: significance about 0.4) while a real end keeps its reach; judge it once more there.
    for n in g.nodes:
        if g.nodes[n]["kind"] == "junction":
            g.nodes[n]["radius_mm"] = float(radius(g.nodes[n]["position_mm"][None])[0])
    if _prune_spurs(g, 0.5 * s.significance, radius):
        for n in g.nodes:
            if g.degree(n) == 1:
                g.nodes[n]["kind"] = "end"

    # Open vessel ends: mark the nearest end node and extend its branch to the cap centre.
    ends = [n for n in g.nodes if g.nodes[n]["kind"] == "end"]
    for cap in lumen.open_ends_mm:
        if not ends:
            break
        dist = [np.linalg.norm(g.nodes[n]["position_mm"] - cap) for n in ends]
        n = ends[int(np.argmin(dist))]
        g.nodes[n]["open_end"] = True
        for _u, _v, _k, d in g.edges(n, keys=True, data=True):
            pts = d["points_mm"]
            # Which end of the polyline touches the node (the stored orientation may be either).
            at_start = bool(
                np.linalg.norm(pts[0] - g.nodes[n]["position_mm"]) < np.linalg.norm(pts[-1] - g.nodes[n]["position_mm"])
            )
            ext = _resample(np.array([cap, g.nodes[n]["position_mm"]]), spacing)
            d["points_mm"] = np.vstack([ext[:-1], pts]) if at_start else np.vstack([pts, ext[::-1][1:]])
        g.nodes[n]["position_mm"] = cap

    # Radii and summary attributes.
    for _n, d in g.nodes(data=True):
        d["radius_mm"] = float(geo.wall_distance(d["position_mm"][None])[0])
        d.pop("weight", None)
    for _u, _v, d in g.edges(data=True):
        r = geo.wall_distance(d["points_mm"])
        d["radius_mm"] = r
        d["length_mm"] = _polyline_length(d["points_mm"])
        d["min_radius_mm"] = float(r.min())
    # Canonical edge orientation: points_mm starts at node u as networkx reports it.
    h = nx.MultiGraph()
    h.add_nodes_from(g.nodes(data=True))
    for u, v, d in g.edges(data=True):
        pts, rad = d["points_mm"], d["radius_mm"]
        if d["u0"] != u:
            pts, rad = pts[::-1], rad[::-1]
        pts.setflags(write=False) if pts.flags.owndata else None
        h.add_edge(
            u,
            v,
            points_mm=np.ascontiguousarray(pts),
            radius_mm=np.ascontiguousarray(rad),
            length_mm=d["length_mm"],
            min_radius_mm=d["min_radius_mm"],
        )
    h = nx.convert_node_labels_to_integers(h, ordering="sorted")
    comps = nx.number_connected_components(h) if h.number_of_nodes() else 0
    return CenterlineGraph(
        graph=h,
        components=int(comps),
        repairs=lumen.repairs,
        pitch_mm=pitch,
        seconds=time.perf_counter() - t0,
        geometry_source=geo,
    )
