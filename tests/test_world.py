"""World loading, validation and the generated phantoms."""

from __future__ import annotations

import filecmp
import re
import subprocess
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
import trimesh

from autonav.errors import UnknownWorldError, WorldError
from autonav.geometry import read_mesh
from autonav.world import list_world_ids, load_world, resolve_world, worlds_dir

from .conftest import WORLD_IDS


def edit(path: Path, pattern: str, repl: str, count: int = 1) -> None:
    text = path.read_text()
    new, n = re.subn(pattern, repl, text, count=count, flags=re.M)
    assert n == count, f"pattern {pattern!r} not found"
    path.write_text(new)


# ---------------------------------------------------------------- the four worlds


def test_four_worlds_load_with_closed_positive_lumens(worlds):
    assert set(worlds) == set(WORLD_IDS)
    for w in worlds.values():
        m = w.lumen.mesh
        assert m.is_watertight and m.is_winding_consistent
        assert m.volume > 0
        assert w.lumen.n_components == 1


def test_straight_channel_dimensions(worlds):
    m = worlds["straight-v1"].lumen.mesh
    ext = m.extents
    assert ext[0] == pytest.approx(186.0, abs=1e-6)
    assert ext[1] == pytest.approx(12.0, abs=1e-3)
    # Volume of a 64-gon prism of circumradius 6 mm.
    area = 0.5 * 64 * 36 * np.sin(2 * np.pi / 64)
    assert m.volume == pytest.approx(area * 186.0, rel=1e-6)


def test_branch_cones_narrow_to_1_2_3_mm(worlds):
    w = worlds["branch-v1"]
    tips = sorted(p.radius_end_mm * 2 for p in w.truth_centerline[1:])
    assert tips == [1.0, 2.0, 3.0]
    assert all(p.radius_start_mm == 3.0 for p in w.truth_centerline)
    # The lumen really narrows: near each tip the wall is at the tip radius.
    for p in w.truth_centerline[1:]:
        e, s = np.array(p.end_mm), np.array(p.start_mm)
        u = (e - s) / np.linalg.norm(e - s)
        q = e - 5.0 * u
        d = -trimesh.proximity.signed_distance(w.lumen.mesh, q[None])[0]
        expect = p.radius_end_mm + (p.radius_start_mm - p.radius_end_mm) * 5.0 / 60.0
        assert abs(abs(d) - expect) < 0.02


def test_maze_start_end_connected_dead_ends_real_and_unique(worlds):
    w = worlds["maze-v1"]
    m = w.lumen.mesh
    # Genus 0: the lumen has no loops, so the START->END route is unique.
    assert m.euler_number == 2
    g = nx.Graph()
    for p in w.truth_centerline:
        g.add_edge(tuple(np.round(p.start_mm, 3)), tuple(np.round(p.end_mm, 3)))
    assert nx.is_tree(g)
    start, end = tuple(np.round(w.start.position_mm, 3)), tuple(np.round(w.goals[0].position_mm, 3))
    assert nx.has_path(g, start, end)
    leaves = [n for n, d in g.degree() if d == 1]
    dead = [n for n in leaves if n not in (start, end)]
    assert len(dead) == 7
    # Each dead end is closed: inside at the cell, outside just past the corridor end.
    for n in dead:
        (nb,) = list(g.neighbors(n))
        u = np.subtract(n, nb) / np.linalg.norm(np.subtract(n, nb))
        inside, beyond = np.array(n), np.array(n) + (3.5 + 0.5) * u
        assert m.contains(np.array([inside, beyond])).tolist() == [True, False]
    # Solution: the shortest path bends six times -> seven straight moves.
    path = np.array(nx.shortest_path(g, start, end))
    d = np.diff(path, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    turns = int(np.sum(np.einsum("ij,ij->i", d[1:], d[:-1]) < 0.99))
    assert turns + 1 == 7


def test_fiducials_lie_in_the_block_outside_the_lumen(worlds):
    for wid in ("straight-v1", "branch-v1", "maze-v1"):
        w = worlds[wid]
        block = read_mesh(w.twin_mesh_path)
        shells = block.split(only_watertight=False, repair=False)
        outer = max(shells, key=lambda s: abs(s.volume))
        pts = np.array([f.position_mm for f in w.fiducials])
        assert outer.contains(pts).all(), wid
        assert not w.lumen.mesh.contains(pts).any(), wid
    s = worlds["straight-v1"]
    xs = sorted(f.position_mm[0] for f in s.fiducials)
    assert xs[0] < 0 < 186 < xs[1]  # at both ends of the channel


def test_aorta_repair_is_reported(worlds):
    reps = worlds["aorta-v1"].lumen.repairs
    assert any("merged duplicated vertices" in r for r in reps)
    assert any("flipped inward-wound faces" in r for r in reps)
    raw = trimesh.load(worlds_dir() / "aorta-v1" / "aorta-surface.stl", process=False, force="mesh")
    assert not raw.is_watertight  # the raw file really needs the repair


def test_resolve_by_path_and_unknown_id(worlds):
    w = resolve_world(str(worlds_dir() / "maze-v1" / "world.toml"))
    assert w.id == "maze-v1"
    with pytest.raises(UnknownWorldError, match="unknown world 'nope'"):
        resolve_world("nope")


# ---------------------------------------------------------------- generator


def test_autonav_worlds_adds_a_folder_to_the_built_ins(world_copy, monkeypatch):
    import re

    toml = world_copy("maze-v1")
    extra = toml.parent.parent
    renamed = extra / "my-maze"
    toml.parent.rename(renamed)
    text = (renamed / "world.toml").read_text()
    (renamed / "world.toml").write_text(re.sub(r'^id = ".*"$', 'id = "my-maze"', text, count=1, flags=re.M))
    monkeypatch.setenv("AUTONAV_WORLDS", str(extra))
    ids = list_world_ids()
    assert "my-maze" in ids and {"straight-v1", "branch-v1", "maze-v1", "aorta-v1"} <= set(ids)
    assert resolve_world("my-maze").id == "my-maze"
    assert resolve_world("maze-v1").path.parent.parent == worlds_dir()  # built-ins still found


def test_generator_is_deterministic_and_matches_committed(tmp_path):
    gen = worlds_dir() / "generate.py"
    for out in ("a", "b"):
        subprocess.run([sys.executable, str(gen), "--out", str(tmp_path / out)], check=True, capture_output=True)
    for wid in WORLD_IDS:
        a, b = tmp_path / "a" / wid, tmp_path / "b" / wid
        files = sorted(p.name for p in a.iterdir())
        assert files == sorted(p.name for p in b.iterdir())
        _, mismatch, errors = filecmp.cmpfiles(a, b, files, shallow=False)
        assert not mismatch and not errors, (wid, mismatch)
        committed = worlds_dir() / wid
        assert (a / "world.toml").read_text() == (committed / "world.toml").read_text(), wid
        new, old = load_world(a), load_world(committed)
        assert new.lumen.mesh.volume == pytest.approx(old.lumen.mesh.volume, rel=1e-9)
        assert len(new.lumen.mesh.faces) == len(old.lumen.mesh.faces)


# ---------------------------------------------------------------- validation: one test per error


def test_missing_mesh_file(world_copy):
    p = world_copy("straight-v1")
    (p.parent / "lumen.stl").unlink()
    with pytest.raises(WorldError, match=r"\[meshes.lumen\] mesh file 'lumen.stl' not found") as e:
        load_world(p)
    assert e.value.file == str(p) and e.value.key == "meshes.lumen"


def test_non_watertight_lumen(world_copy):
    p = world_copy("straight-v1")
    m = trimesh.load(p.parent / "lumen.stl", process=False, force="mesh")
    torn = trimesh.Trimesh(m.vertices, m.faces[5:], process=False)  # drop a few faces: a hole
    torn.export(p.parent / "lumen.stl")
    with pytest.raises(
        WorldError,
        match=r"\[meshes.lumen\] lumen.stl: lumen is not watertight \(\d+ open boundary edges in 1 hole\(s\), "
        r"the largest around \(84\.\d+, -4\.\d+, 4\.\d+\) mm\)",
    ):
        load_world(p)


def test_corrupt_mesh_file(world_copy):
    p = world_copy("straight-v1")
    (p.parent / "lumen.stl").write_bytes(b"solid junk\nfacet oops\n")
    with pytest.raises(WorldError, match=r"\[meshes.lumen\]"):
        load_world(p)


def test_start_outside_lumen(world_copy):
    p = world_copy("maze-v1")
    edit(p, r"^position_mm = \[0.0, 0.0, 0.0\]", "position_mm = [6.0, 6.0, 0.0]")
    with pytest.raises(WorldError, match=r"\[start.position_mm\] point .* lies outside the lumen \(2.50 mm"):
        load_world(p)


def test_goal_outside_lumen(world_copy):
    p = world_copy("maze-v1")
    edit(p, r"^position_mm = \[84.0, 12.0, 0.0\]", "position_mm = [84.0, 12.0, 20.0]")
    with pytest.raises(WorldError, match=r"\[goals\[0\].position_mm\] point .* outside the lumen"):
        load_world(p)


def test_unknown_robot_kind(world_copy):
    p = world_copy("maze-v1")
    edit(p, r'^kind = "bead"', 'kind = "snake"')
    with pytest.raises(WorldError, match=r"\[robot.kind\] unknown robot kind 'snake'"):
        load_world(p)


def test_negative_size(world_copy):
    p = world_copy("maze-v1")
    edit(p, r"^diameter_mm = 5.0", "diameter_mm = -5.0")
    with pytest.raises(WorldError, match=r"\[robot.diameter_mm\] must be positive, got -5"):
        load_world(p)


def test_missing_key(world_copy):
    p = world_copy("maze-v1")
    edit(p, r"^moment_A_m2 = 113.0\n", "")
    with pytest.raises(WorldError, match=r"\[magnet.moment_A_m2\] missing key"):
        load_world(p)


def test_wrong_type(world_copy):
    p = world_copy("maze-v1")
    edit(p, r"^pixel_size_mm = 0.2", 'pixel_size_mm = "small"')
    with pytest.raises(WorldError, match=r"\[imaging.pixel_size_mm\] must be a number"):
        load_world(p)


def test_invalid_toml(world_copy):
    p = world_copy("maze-v1")
    p.write_text(p.read_text() + "\n[robot\n")
    with pytest.raises(WorldError, match="is not valid TOML"):
        load_world(p)


def test_too_few_fiducials(world_copy):
    p = world_copy("straight-v1")
    edit(p, r'^\[\[fiducials\]\]\nname = "F_RIGHT"\nposition_mm = .*\ndiameter_mm = 2.0\n', "")
    with pytest.raises(WorldError, match=r"\[fiducials\] needs at least 2 fiducials"):
        load_world(p)


def test_mesh_path_escaping_world_folder(world_copy):
    p = world_copy("straight-v1")
    edit(p, r'^lumen = "lumen.stl"', 'lumen = "../../etc/passwd"')
    with pytest.raises(WorldError, match=r"\[meshes.lumen\] .* points outside the world folder"):
        load_world(p)


def test_home_beyond_reach(world_copy):
    p = world_copy("maze-v1")
    edit(p, r"^reach_mm = 800.0", "reach_mm = 100.0")
    with pytest.raises(WorldError, match=r"\[arm.home_mm\] home pose is beyond the arm's reach"):
        load_world(p)


def test_duplicate_goal_name(world_copy):
    p = world_copy("branch-v1")
    edit(p, r'^name = "END_B2"', 'name = "END_B1"')
    with pytest.raises(WorldError, match=r"\[goals\[1\].name\] duplicate point name 'END_B1'"):
        load_world(p)


def test_world_file_missing(tmp_path):
    with pytest.raises(WorldError, match="world file not found"):
        load_world(tmp_path / "nothing" / "world.toml")


def test_no_meshes(world_copy):
    p = world_copy("maze-v1")
    edit(p, r'^twin = "twin.obj"\n', "")
    with pytest.raises(WorldError, match=r"\[meshes\] needs 'twin' and/or 'lumen'"):
        load_world(p)
