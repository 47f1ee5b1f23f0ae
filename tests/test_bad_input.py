"""The bad-input cases of the edges issue, each through the CLI: a named error and exit 2, no traceback.

Each case builds its input with known defects in ``tmp_path`` (a PNG whose header claims
100000 x 100000 px, a truncated JPEG, all-NaN TIFFs, a zero calibration matrix, a world with a
1e6 pps pulse rate...) and checks the message names the problem.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from autonav.cli import main
from autonav.world import worlds_dir
from tests.helpers import png_claiming


def cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(list(argv))
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


def refused(argv: list[str], *needles: str) -> str:
    code, _, err = cli(*argv)
    assert code == 2, (argv, code, err)
    assert "Traceback" not in err
    for n in needles:
        assert n in err, (argv, err)
    return err


@pytest.fixture
def bead_png(tmp_path: Path) -> Path:
    img = np.full((480, 640), 200, np.uint8)
    cv2.circle(img, (300, 200), 8, 60, -1)
    p = tmp_path / "bead.png"
    cv2.imwrite(str(p), img)
    return p


def _huge_png(p: Path, w: int, h: int) -> Path:
    p.write_bytes(png_claiming(w, h))
    return p


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--radius-px", "0"], "--radius-px"),
        (["--radius-px", "nan", "--detector", "classical"], "--radius-px"),
        (["--radius-px", "inf"], "--radius-px"),
    ],
)
def test_detect_radius_out_of_range(bead_png: Path, args: list[str], needle: str) -> None:
    refused(["detect", str(bead_png), *args], needle, "[0.5, 200] px")


def test_image_header_over_the_pixel_limit_is_refused_before_decoding(tmp_path: Path) -> None:
    p = _huge_png(tmp_path / "huge.png", 100_000, 100_000)
    refused(["detect", str(p)], "100000 x 100000 px is over the limit")
    p = _huge_png(tmp_path / "big.png", 10_000, 10_000)  # the 12 GB case
    refused(["detect", str(p)], "10000 x 10000 px is over the limit")


def test_truncated_jpeg_and_png_are_refused(tmp_path: Path, bead_png: Path) -> None:
    img = cv2.imread(str(bead_png), cv2.IMREAD_GRAYSCALE)
    for suffix in (".jpg", ".png"):
        ok, buf = cv2.imencode(suffix, img)
        assert ok
        p = tmp_path / f"cut{suffix}"
        p.write_bytes(buf.tobytes()[: len(buf) // 2])
        refused(["detect", str(p)], str(p), "truncated")


def test_folder_of_nan_tiffs_is_refused(tmp_path: Path) -> None:
    d = tmp_path / "nan"
    d.mkdir()
    for i in range(3):
        cv2.imwrite(str(d / f"f{i}.tiff"), np.full((64, 64), np.nan, np.float32))
    refused(["track", str(d), "--world", "maze-v1"], "f0.tiff", "4096 of 4096 pixels are NaN or infinite")


def test_track_arguments_and_calibrations(tmp_path: Path, bead_png: Path) -> None:
    refused(["track", str(bead_png), "--world", "maze-v1", "--fps", "0"], "--fps")
    refused(["track", "camera:-1", "--world", "maze-v1"], "camera index must be in [0, 63]")
    zero = tmp_path / "zero.json"
    zero.write_text(json.dumps({"T_image_twin": [[0, 0, 0]] * 3}))
    refused(["track", str(bead_png), "--world", "maze-v1", "--calib", str(zero)], "degenerate")
    nan = tmp_path / "nan.json"
    nan.write_text('{"T_image_twin": [[NaN, 0, 0], [0, 1, 0], [0, 0, 1]]}')
    refused(["track", str(bead_png), "--world", "maze-v1", "--calib", str(nan)], "NaN or infinite")
    boolean = tmp_path / "bool.json"
    boolean.write_text('{"T_image_twin": [[true, 0, 0], [0, 1, 0], [0, 0, 1]]}')
    refused(["track", str(bead_png), "--world", "maze-v1", "--calib", str(boolean)], "3 rows of 3 numbers")


def test_unwritable_outputs_are_refused_before_the_work(tmp_path: Path) -> None:
    missing = tmp_path / "no" / "such" / "folder"
    refused(["run", "straight-v1", "--video", str(missing / "v.mp4")], "does not exist")
    refused(["run", "straight-v1", "--record", str(missing / "r.html")], "does not exist")
    refused(["run", "straight-v1", "--record", str(tmp_path)], "is a folder")
    refused(["centerline", "straight-v1", "--html", str(missing / "c.html")], "does not exist")


def test_a_pitch_out_of_range_or_too_fine_for_the_box_is_refused_by_name() -> None:
    refused(["centerline", "straight-v1", "--pitch-mm", "0"], "--pitch-mm", "(0, 50) mm")
    refused(["plan", "maze-v1", "--start", "START", "--goal", "END", "--pitch-mm", "nan"], "--pitch-mm")
    # 0.01 mm in straight-v1's 186 x 12 x 12 mm box is 2.7e10 voxels: refused before allocating any.
    err = refused(["centerline", "straight-v1", "--pitch-mm", "0.01"], "0.01 mm pitch puts 2.71e+10 voxels")
    assert "186.0 x 12.0 x 12.0 mm box" in err and "give a pitch of about 0.077 mm or coarser" in err
    code, out, err = cli("centerline", "straight-v1", "--pitch-mm", "0.8", "--json")
    assert code == 0, err
    assert json.loads(out)["pitch_mm"] == 0.8


def test_a_mesh_in_metres_is_noted_and_read_with_mesh_units(tmp_path: Path) -> None:
    # A 50 mm tube of radius 3 mm, saved once in mm and once in metres.
    tube = trimesh.creation.cylinder(radius=3.0, height=50.0, sections=48)
    tube.export(tmp_path / "tube_mm.stl")
    tube.apply_scale(0.001)
    tube.export(tmp_path / "tube_m.stl")
    code, out, err = cli("centerline", str(tmp_path / "tube_mm.stl"), "--json")
    assert code == 0 and "--mesh-units" not in err
    in_mm = json.loads(out)["edges"][0]
    code, out, err = cli("centerline", str(tmp_path / "tube_m.stl"))
    assert code == 0 and "only 0.05 mm across" in err and "--mesh-units m" in err
    assert "0.0443 mm" in out  # the branch's length shown, not rounded to 0.0
    code, out, err = cli("centerline", str(tmp_path / "tube_m.stl"), "--mesh-units", "m", "--json")
    assert code == 0 and "--mesh-units" not in err
    in_m = json.loads(out)["edges"][0]
    assert abs(in_m["length_mm"] - in_mm["length_mm"]) < 1e-3 * in_mm["length_mm"]
    assert abs(in_m["min_radius_mm"] - in_mm["min_radius_mm"]) < 1e-3 * in_mm["min_radius_mm"]
    code, out, _ = cli(
        "plan", str(tmp_path / "tube_m.stl"), "--mesh-units", "m", "--start", "0,0,-20", "--goal", "0,0,20", "--json"
    )
    assert code == 0 and abs(json.loads(out)["length_mm"] - 40.0) < 0.5
    refused(["centerline", "maze-v1", "--mesh-units", "m"], "--mesh-units m", "maze-v1 is a world")
    refused(["centerline", str(tmp_path / "tube_m.stl"), "--mesh-units", "km"], "--mesh-units")


@pytest.mark.parametrize(
    ("key", "value", "needle"),
    [
        ("image_size_px", "[100000, 100000]", "[imaging.image_size_px] must be two integers in [16, 4096] px"),
        ("pulse_rate_pps", "1e6", "[imaging.pulse_rate_pps] must be in [0.5, 120] pps"),
    ],
)
def test_world_imaging_limits(tmp_path: Path, key: str, value: str, needle: str) -> None:
    dst = tmp_path / "w"
    shutil.copytree(worlds_dir() / "maze-v1", dst)
    toml = dst / "world.toml"
    lines = [f"{key} = {value}" if ln.startswith(f"{key} =") else ln for ln in toml.read_text().splitlines()]
    toml.write_text("\n".join(lines) + "\n")
    refused(["show", str(dst)], needle)
    refused(["run", str(dst), "--perception", "truth", "--max-time", "1"], needle)


def test_world_types_are_checked(tmp_path: Path) -> None:
    dst = tmp_path / "w"
    shutil.copytree(worlds_dir() / "maze-v1", dst)
    toml = dst / "world.toml"
    base = toml.read_text()
    toml.write_text(base.replace("[robot]\n", "[robot]\nhandedness = true\n", 1))
    refused(["show", str(dst)], "[robot.handedness] must be 1 (right) or -1 (left), got True")
    cut = base.index("[[truth.centerline]]")
    toml.write_text(base[:cut] + "[truth]\ncenterline = [1, 2, 3]\n")
    refused(["show", str(dst)], "[truth.centerline[0]] must be a table")


def test_run_and_plan_numbers(tmp_path: Path) -> None:
    refused(["run", "maze-v1", "--max-time", "nan"], "--max-time")
    refused(["run", "maze-v1", "--pps", "1e6"], "--pps")
    tube = trimesh.creation.cylinder(radius=5, height=40, sections=32)
    p = tmp_path / "tube.stl"
    tube.export(p)
    # A 20 mm robot does not "fit" a 10 mm tube with a NaN margin: the margin is refused.
    refused(
        ["plan", str(p), "--start", "0,0,-10", "--goal", "0,0,10", "--robot-diameter", "20", "--margin", "nan"],
        "--margin",
    )


def test_negative_coordinates_in_the_documented_form() -> None:
    code, out, err = cli("plan", "maze-v1", "--start", "-40,0,0", "--goal", "END", "--json")
    # Parsed as a point (and found outside this maze's lumen), not as an unknown option.
    assert code == 2 and "start (-40.00, 0.00, 0.00) mm lies outside the lumen" in err, err
    w = json.loads(cli("show", "maze-v1", "--json")[1])
    x, y, z = w["start"]["position_mm"]
    code, out, err = cli("plan", "maze-v1", "--start", f"{x},{y},{z}", "--goal", f"{x + 0.0},{-1e-9 + y},{z}", "--json")
    assert code == 0, err


def test_valid_meshes_with_inverted_normals_or_missing_materials_are_accepted(tmp_path: Path) -> None:
    m = trimesh.creation.cylinder(radius=5, height=40, sections=32)
    m.invert()
    inv = tmp_path / "inverted.stl"
    m.export(inv)
    code, out, err = cli("centerline", str(inv), "--json")
    assert code == 0, err
    g = json.loads(out)
    assert sorted(n["kind"] for n in g["nodes"]) == ["end", "end"] and len(g["edges"]) == 1
    assert "flipped inward-wound faces" in g["repairs"]
    obj = tmp_path / "tube.obj"
    text = trimesh.creation.cylinder(radius=5, height=40, sections=32).export(file_type="obj")
    obj.write_text("mtllib missing.mtl\nusemtl nothing\n" + str(text))
    code, out, err = cli("centerline", str(obj), "--json")
    assert code == 0, err
