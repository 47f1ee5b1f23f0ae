"""Centerline extraction on meshes with known truth, and on the built-in worlds."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import trimesh

from autonav.errors import NonWatertightMeshError, SelfIntersectingMeshError, SettingsError
from autonav.geometry import _boundary_loops, prepare_lumen
from autonav.planning.centerline import CenterlineSettings, extract_centerline
from autonav.planning.compare import score_against_pieces, score_against_polylines
from autonav.world import TruthPiece, worlds_dir

from .conftest import tube, union


def piece(a, b, r0, r1=None) -> TruthPiece:
    return TruthPiece(tuple(map(float, a)), tuple(map(float, b)), r0, r0 if r1 is None else r1)


def assert_bars(score, mean_rel=0.1, max_rel=0.3, radius_rel=0.1):
    assert score.mean_dev_rel <= mean_rel, score
    assert score.max_dev_rel <= max_rel, score
    assert score.median_radius_err_rel <= radius_rel, score
    assert score.coverage > 0.9


def test_straight_tube_axis_and_radius(straight_tube):
    cl = extract_centerline(straight_tube)
    assert len(cl.endpoints) == 2 and cl.junctions == []
    s = score_against_pieces(cl, [piece((0, 0, 0), (40, 0, 0), 2.0)])
    assert s.max_dev_mm < 0.05
    # 48-gon: inscribed radius 2 cos(pi/48) = 1.9957 mm.
    assert s.median_radius_err_rel < 0.01
    ((_, _, d),) = cl.graph.edges(data=True)
    assert 33.0 < d["length_mm"] < 40.0  # the medial axis stops about a radius before a flat cap


def test_y_junction_single_node(y_junction):
    cl = extract_centerline(y_junction)
    assert len(cl.endpoints) == 3
    assert len(cl.junctions) == 1  # one node, not a cluster of spurs
    j = cl.graph.nodes[cl.junctions[0]]
    assert cl.graph.degree(cl.junctions[0]) == 3
    # The maximal inscribed sphere of the fork sits a little downstream of the axes' meeting point.
    assert np.linalg.norm(j["position_mm"] - [30, 0, 0]) < 3.0
    truth = [piece((0, 0, 0), (30, 0, 0), 2.0)] + [
        piece((30, 0, 0), (30 + 30 * np.cos(np.radians(a)), 30 * np.sin(np.radians(a)), 0), 2.0) for a in (40, -40)
    ]
    assert_bars(score_against_pieces(cl, truth, junction_zone="overlap"))


def test_t_junction_square_corridors(t_junction):
    cl = extract_centerline(t_junction)
    assert (len(cl.endpoints), len(cl.junctions)) == (3, 1)
    j = cl.graph.nodes[cl.junctions[0]]["position_mm"]
    assert np.linalg.norm(j[:2] - [20, 0]) < 1.0
    truth = [piece((0, 0, 0), (20, 0, 0), 2.0), piece((20, 0, 0), (40, 0, 0), 2.0), piece((20, 0, 0), (20, 25, 0), 2.0)]
    assert_bars(score_against_pieces(cl, truth))


def test_flat_2d_phantom_with_dead_end(flat_maze):
    cl = extract_centerline(flat_maze)
    # Ends: (0,0), (30,20) and the dead end (15,12); one junction at (15,0); the corner is no node.
    assert (len(cl.endpoints), len(cl.junctions)) == (3, 1)
    truth = [
        piece((0, 0, 0), (15, 0, 0), 0.75),
        piece((15, 0, 0), (30, 0, 0), 0.75),
        piece((30, 0, 0), (30, 20, 0), 0.75),
        piece((15, 0, 0), (15, 12, 0), 0.75),
    ]
    s = score_against_pieces(cl, truth)
    assert_bars(s)
    _, rad = cl.all_points()
    assert np.median(rad) == pytest.approx(0.75, rel=0.05)  # thin flat channel: radius is half the height


def test_torus_is_one_loop(torus):
    cl = extract_centerline(torus)
    assert cl.endpoints == [] and cl.junctions == []
    assert cl.graph.number_of_nodes() == 1 and cl.graph.number_of_edges() == 1
    ((u, v, d),) = cl.graph.edges(data=True)
    assert u == v  # a self-loop
    assert d["length_mm"] == pytest.approx(2 * np.pi * 15.0, rel=0.03)
    pts, rad = cl.all_points()
    ring = np.abs(np.linalg.norm(pts[:, :2], axis=1) - 15.0)
    assert ring.mean() < 0.1 and np.abs(pts[:, 2]).max() < 0.1
    assert np.median(rad) == pytest.approx(2.0, rel=0.03)


def test_cavity_inside_block_is_extracted(straight_tube):
    block = trimesh.creation.box(bounds=[[-5, -6, -6], [45, 6, 6]])
    cav = straight_tube.copy()
    cav.invert()
    phantom = trimesh.util.concatenate([block, cav])
    cl = extract_centerline(phantom)
    assert any("inner shell" in r for r in cl.repairs)
    assert len(cl.endpoints) == 2
    s = score_against_pieces(cl, [piece((0, 0, 0), (40, 0, 0), 2.0)])
    assert s.max_dev_mm < 0.05


def test_open_ended_tube_is_capped_and_ends_marked():
    m = trimesh.creation.cylinder(radius=2.0, height=40.0, sections=48)
    m.apply_translation([0, 0, 20])
    # Remove both cap fans: an open vessel surface.
    keep = np.abs(m.face_normals[:, 2]) < 0.5
    open_tube = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
    assert not open_tube.is_watertight
    cl = extract_centerline(open_tube)
    assert any("capped 2 open end" in r for r in cl.repairs)
    ends = [cl.graph.nodes[n] for n in cl.endpoints]
    assert len(ends) == 2 and all(e["open_end"] for e in ends)
    z = sorted(e["position_mm"][2] for e in ends)
    assert z[0] == pytest.approx(0.0, abs=0.05) and z[1] == pytest.approx(40.0, abs=0.05)
    ((_, _, d),) = cl.graph.edges(data=True)
    assert d["length_mm"] == pytest.approx(40.0, abs=0.1)


def test_flipped_normals_are_repaired(straight_tube):
    inv = straight_tube.copy()
    inv.invert()
    assert inv.volume < 0
    cl = extract_centerline(inv)
    assert "flipped inward-wound faces" in cl.repairs
    assert len(cl.endpoints) == 2


def test_unmerged_stl_is_repaired(straight_tube):
    data = straight_tube.export(file_type="stl")
    raw = trimesh.load(io.BytesIO(data), file_type="stl", process=False, force="mesh")
    assert not raw.is_watertight  # STL stores every triangle's own vertices
    cl = extract_centerline(raw)
    assert any(r.startswith("merged duplicated vertices") for r in cl.repairs)
    assert len(cl.endpoints) == 2


def test_disconnected_lumens_are_reported(straight_tube):
    other = straight_tube.copy()
    other.apply_translation([0, 20, 0])
    cl = extract_centerline(trimesh.util.concatenate([straight_tube, other]))
    assert cl.components == 2
    assert len(cl.endpoints) == 4


def test_crossing_shells_are_joined_into_one_lumen():
    a = union(tube((0, 0, 0), (30, 0, 0), 3.0))
    b = union(tube((15, -15, 0), (15, 15, 0), 3.0))
    crossed = trimesh.util.concatenate([a, b])  # two closed tubes through each other, not unioned
    cl = extract_centerline(crossed)
    assert any("boolean union" in r for r in cl.repairs)
    assert cl.components == 1
    assert len(cl.endpoints) == 4 and len(cl.junctions) == 1
    # The crossing's wall distance is flat (3 mm) along both axes near the centre, so the
    # junction is only determined to a fraction of the radius there.
    j = cl.graph.nodes[cl.junctions[0]]["position_mm"]
    assert np.linalg.norm(j - [15, 0, 0]) < 0.3 * 3.0


def _folded_box() -> trimesh.Trimesh:
    """One closed, consistently wound shell whose top centre is pushed through its floor."""
    m = trimesh.creation.box([20.0, 20.0, 10.0])
    v, f = trimesh.remesh.subdivide(m.vertices, m.faces)
    v, f = trimesh.remesh.subdivide(v, f)
    m = trimesh.Trimesh(v, f, process=False)
    m.merge_vertices()
    top = np.nonzero(np.all(np.isclose(m.vertices, [0, 0, 5]), axis=1))[0][0]
    v = m.vertices.copy()
    v[top] = [0, 0, -9.0]
    return trimesh.Trimesh(v, m.faces, process=False)


def test_self_intersecting_shell_is_refused_with_the_place():
    m = _folded_box()
    assert m.is_watertight and m.is_winding_consistent
    with pytest.raises(SelfIntersectingMeshError, match=r"intersects itself: faces \d+ and \d+ cross near \(") as e:
        extract_centerline(m)
    # The named place lies on the floor (z = -5), where the pushed faces go through it.
    xyz = [float(t) for t in str(e.value).split("near (")[1].split(")")[0].split(",")]
    assert abs(xyz[2] + 5.0) < 1e-6 and abs(xyz[0]) <= 10 and abs(xyz[1]) <= 10


def _bow_tie(straight_tube: trimesh.Trimesh) -> trimesh.Trimesh:
    m = straight_tube.copy()
    m.merge_vertices()
    # Remove the faces around two vertices that share a face: the hole's boundary is not a simple loop.
    f = m.faces
    v0 = f[0, 0]
    star = np.nonzero((f == v0).any(axis=1))[0]
    nb = [x for x in f[star].ravel() if x != v0][0]
    star2 = np.nonzero((f == nb).any(axis=1))[0]
    keep = np.ones(len(f), bool)
    keep[star] = False
    keep[star2[:1]] = False
    torn = trimesh.Trimesh(m.vertices, f[keep], process=False)
    # One more cut touching the boundary at a single vertex makes a bow-tie.
    e = torn.faces
    b_edges = trimesh.grouping.group_rows(torn.edges_sorted, require_count=1)
    bv = torn.edges[b_edges][0, 0]
    touching = np.nonzero((e == bv).any(axis=1))[0]
    far = [t for t in touching if not np.isin(e[t], torn.edges[b_edges].ravel()).sum() >= 2]
    if far:
        keep2 = np.ones(len(e), bool)
        keep2[far[0]] = False
        torn = trimesh.Trimesh(torn.vertices, e[keep2], process=False)
    return torn


def test_a_hole_whose_rim_touches_itself_is_closed_as_simple_loops(straight_tube):
    torn = _bow_tie(straight_tube)
    assert not torn.is_watertight
    lumen = prepare_lumen(torn)
    assert lumen.mesh.is_watertight and lumen.mesh.is_winding_consistent
    assert abs(lumen.mesh.volume - straight_tube.volume) < 0.02 * straight_tube.volume


def test_a_rim_walked_both_ways_cannot_be_closed():
    # Two faces on an edge, wound against each other and left so (no consistent winding is
    # taken here): vertex 0 starts two rim edges and ends none, so no loop closes.
    v = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]])
    m = trimesh.Trimesh(v, np.array([[0, 1, 2], [0, 3, 2]]), process=False)
    with pytest.raises(NonWatertightMeshError, match="do not form closed loops"):
        _boundary_loops(m)


def test_faces_wound_against_each_other_beside_a_hole_are_closed(straight_tube):
    m = straight_tube.copy()
    m.merge_vertices()
    f = m.faces.copy()
    hole = np.zeros(len(f), bool)
    hole[[5]] = True
    at = np.flatnonzero((f == f[5, 0]).any(axis=1) & ~hole)
    f[at[:2]] = f[at[:2], ::-1]  # two of the hole's neighbours turned over
    lumen = prepare_lumen(trimesh.Trimesh(m.vertices, f[~hole], process=False))
    assert lumen.mesh.is_watertight and lumen.mesh.is_winding_consistent
    assert abs(lumen.mesh.volume - straight_tube.volume) < 0.02 * straight_tube.volume


def test_settings_are_validated():
    with pytest.raises(SettingsError):
        CenterlineSettings(pitch_mm=-1)
    with pytest.raises(SettingsError):
        CenterlineSettings(refine_iterations=-3)


# ------------------------------------------------------------------ built-in worlds against their truth


@pytest.mark.parametrize("wid", ["straight-v1", "maze-v1"])
def test_generated_worlds_meet_the_bars(worlds, wid):
    w = worlds[wid]
    cl = extract_centerline(w.lumen)
    s = score_against_pieces(cl, w.truth_centerline)
    assert (s.endpoints, s.junctions) == (s.ref_endpoints, s.ref_junctions)
    assert_bars(s)


def test_branch_world_topology_and_accuracy(worlds):
    w = worlds["branch-v1"]
    cl = extract_centerline(w.lumen)
    s = score_against_pieces(cl, w.truth_centerline, junction_zone="overlap")
    assert (s.endpoints, s.junctions) == (4, 1)
    assert_bars(s)
    # One radius around the junction is not enough at a 30-degree fork: the tubes overlap
    # for r / sin(15 deg) = 11.6 mm, where the medial axis leaves the cones' axes.
    s1 = score_against_pieces(cl, w.truth_centerline, junction_zone="radius")
    assert s1.mean_dev_rel <= 0.1 and s1.median_radius_err_rel <= 0.1


def test_aorta_against_vmtk(worlds):
    w = worlds["aorta-v1"]
    cl = extract_centerline(w.lumen)
    ref = json.loads((worlds_dir() / "aorta-v1" / "vmtk-centerlines.json").read_text())
    pts = [np.array(c["points_mm"]) for c in ref["centerlines"]]
    rad = [np.array(c["max_inscribed_radius_mm"]) for c in ref["centerlines"]]
    s = score_against_polylines(cl, pts, rad)
    assert (len(cl.endpoints), len(cl.junctions)) == (3, 1)
    assert s.mean_dev_mm <= 0.5 and s.median_radius_err_rel <= 0.1
    # Everywhere within 0.3 r; the largest deviation (1.7 mm, 0.28 r) is at the bifurcation
    # node itself, which VMTK's inlet-to-outlet lines cross separately. Outside the junction's
    # inscribed sphere the bar is the one measured before the generality work (1.5 mm).
    assert s.max_dev_rel <= 0.3
    s_out = score_against_polylines(cl, pts, rad, exclude_junction_radii=1.0)
    assert s_out.max_dev_mm <= 1.5


def test_a_neck_thinner_than_the_pitch_keeps_the_graph_in_one_piece():
    # Two tubes joined by a 0.6 mm neck, voxelized at 0.8 mm: the neck's voxel centres all lie
    # outside it, so the voxels fall in two pieces, but the surface is one shell, and the
    # centerline must be one piece from end to end (a Murray twig at the box cap's pitch).
    mesh = union(tube((0, 0, 0), (30, 0, 0), 2.0), tube((29, 0, 0), (34, 0, 0), 0.3), tube((33, 0, 0), (50, 0, 0), 1.5))
    for pitch in (0.8, 1.0):
        cl = extract_centerline(mesh, CenterlineSettings(pitch_mm=pitch))
        assert cl.components == 1 and len(cl.endpoints) == 2 and not cl.junctions
        ((_, _, d),) = cl.graph.edges(data=True)
        off_axis = np.linalg.norm(d["points_mm"][:, 1:], axis=1)
        in_neck = (d["points_mm"][:, 0] > 29.0) & (d["points_mm"][:, 0] < 34.0)
        assert off_axis.max() <= 0.5 and off_axis[in_neck].max() <= 0.2  # through the neck
        assert d["length_mm"] == pytest.approx(46.5, abs=1.5)
        assert 0.1 <= d["min_radius_mm"] <= 0.3  # the neck's 0.3 mm, a little less between the samples


def test_surface_genus_of_a_triangle_soup_with_signed_zeros():
    # An unmerged soup (every face its own three vertices, as an STL reads) whose coincident
    # vertices differ only in the sign of a zero coordinate is still one torus: one handle.
    from autonav.planning.centerline import surface_genus

    tor = trimesh.creation.torus(10.0, 3.0)
    v = tor.triangles.reshape(-1, 3).copy()
    zero = v[::2] == 0.0
    assert zero.any()
    v[::2][zero] = -0.0
    soup = trimesh.Trimesh(v, np.arange(len(v)).reshape(-1, 3), process=False)
    assert surface_genus(tor) == 1 and surface_genus(soup) == 1
