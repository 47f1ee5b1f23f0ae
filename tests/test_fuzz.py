"""Property-based fuzzing of every edge: world files, calibration files, frames, meshes, CLI arguments.

Each property: the command (run in-process through ``autonav.cli.main``) exits 0, 2, 3 or 4,
never with a traceback; it ends within a bounded time (an alarm fails a hang); and no output
file is left half-written (every output is whole or absent, no temporary ``.part`` file is
left). Hypothesis is derandomized (the same cases in CI each time) and keeps no database.
Sizes (examples per component) are in ``EXAMPLES``; ``AUTONAV_FUZZ_SCALE`` multiplies them.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import signal
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from autonav.cli import main
from autonav.errors import CalibrationError, FrameError, MeshError
from autonav.geometry import prepare_lumen, read_mesh
from autonav.perception.calibrate import load_calibration
from autonav.perception.sources import read_image
from autonav.world import worlds_dir
from tests.helpers import png_claiming

EXAMPLES = {
    "world": 40,
    "calibration": 150,
    "frame": 60,
    "detect": 15,
    "mesh": 40,
    "mesh_cli": 10,
    "cli": 60,
    "run": 8,
}
ALLOWED_EXIT = {0, 2, 3, 4}
CASE_LIMIT_S = 60  # one example past this is a hang

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGALRM"), reason="needs SIGALRM for the hang bound")


# AUTONAV_FUZZ_SCALE=10 runs ten times the examples with fresh random draws (a longer hunt
# than CI's fixed cases).
SCALE = float(os.environ.get("AUTONAV_FUZZ_SCALE", "1"))


def fuzz(name: str) -> Any:
    return settings(
        max_examples=max(1, int(EXAMPLES[name] * SCALE)),
        deadline=None,
        derandomize=SCALE == 1,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


class Hang(BaseException):
    pass


@contextlib.contextmanager
def time_bound(seconds: int = CASE_LIMIT_S) -> Iterator[None]:
    def on_alarm(*_: object) -> None:
        raise Hang(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


HANG_DIR = Path(tempfile.gettempdir()) / "autonav-fuzz-hangs"


def cli(argv: list[str]) -> tuple[int, str, str]:
    """``autonav ARGV`` in-process: (exit status, stdout, stderr); argparse's exits count as exits.

    A hang keeps its input files in :data:`HANG_DIR` (the command line in ``argv.txt``) to rerun.
    """
    out, err = io.StringIO(), io.StringIO()
    try:
        with time_bound(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
                code = int(exc.code or 0)
    except Hang:
        HANG_DIR.mkdir(exist_ok=True)
        (HANG_DIR / "argv.txt").write_text(" ".join(argv))
        for a in argv:
            if Path(a).is_file():
                shutil.copy(a, HANG_DIR / Path(a).name)
        raise
    return code, out.getvalue(), err.getvalue()


def assert_clean(code: int, err: str, argv: list[str]) -> None:
    assert code in ALLOWED_EXIT, f"exit {code} for {argv}: {err[-500:]}"
    assert "Traceback" not in err, f"traceback for {argv}: {err[-800:]}"
    if code == 2:
        last = err.strip().splitlines()[-1] if err.strip() else ""
        assert "error" in last, f"exit 2 without a named error for {argv}: {err[-300:]}"


def assert_no_partial_files(folder: Path) -> None:
    left = [p.name for p in folder.iterdir() if ".part" in p.name]
    assert not left, f"temporary files left: {left}"


# ----------------------------------------------------------------------------- values

ODD_SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(10**12), max_value=10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1e6, 1e300, -1e-300, 100000, 0.5]),
    st.text(max_size=8),
)
ODD_VALUES = st.one_of(
    ODD_SCALARS,
    st.lists(ODD_SCALARS, max_size=4),
    st.just({}),
    st.lists(st.dictionaries(st.sampled_from(["a", "start_mm", "name"]), ODD_SCALARS, max_size=2), max_size=2),
)


# ----------------------------------------------------------------------------- world files


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_dumps(data: dict[str, Any], prefix: str = "") -> str:
    """A small TOML writer for world files (tables, arrays of tables, inline values)."""
    lines: list[str] = []
    tables: list[tuple[str, Any]] = []
    for k, v in data.items():
        if isinstance(v, dict) and v:
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) and x for x in v):
            tables.append((k, v))
        else:
            lines.append(f"{json.dumps(k)} = {_toml_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{json.dumps(k)}"
        if isinstance(v, dict):
            out += f"\n[{name}]\n" + toml_dumps(v, name + ".")
        else:
            for item in v:
                out += f"\n[[{name}]]\n" + toml_dumps(item, name + ".")
    return out


def _leaves(d: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(d, dict):
        return [p for k, v in d.items() for p in _leaves(v, (*path, k))] or [path]
    if isinstance(d, list) and d and all(isinstance(x, dict) for x in d):
        return [p for i, v in enumerate(d) for p in _leaves(v, (*path, i))]
    return [path]


def _set(d: Any, path: tuple[Any, ...], value: Any, delete: bool) -> None:
    for k in path[:-1]:
        d = d[k]
    if delete and isinstance(d, dict):
        d.pop(path[-1], None)
    else:
        d[path[-1]] = value


@pytest.fixture(scope="module")
def world_folder() -> Iterator[Path]:
    d = Path(tempfile.mkdtemp(prefix="fuzz-world-"))
    shutil.copytree(worlds_dir() / "maze-v1", d / "w")
    yield d / "w"
    shutil.rmtree(d, ignore_errors=True)


BASE_WORLD = tomllib.loads((worlds_dir() / "maze-v1" / "world.toml").read_text())
WORLD_LEAVES = _leaves(BASE_WORLD)


@fuzz("world")
@given(
    st.lists(
        st.tuples(st.sampled_from(WORLD_LEAVES), ODD_VALUES, st.booleans()),
        min_size=1,
        max_size=3,
    )
)
def test_fuzzed_world_files(world_folder: Path, edits: list[tuple[tuple[Any, ...], Any, bool]]) -> None:
    data = json.loads(json.dumps(BASE_WORLD))
    for path, value, delete in edits:
        _set(data, path, value, delete)
    try:
        text = toml_dumps(data)
        tomllib.loads(text)
    except (TypeError, ValueError, tomllib.TOMLDecodeError):
        text = "this is = [not toml"  # the writer cannot express it: a malformed file instead
    (world_folder / "world.toml").write_text(text, encoding="utf-8")
    argv = ["show", str(world_folder), "--json"]
    code, out, err = cli(argv)
    event(f"exit {code}")
    assert_clean(code, err, argv)
    assert code in (0, 2)
    if code == 0:
        json.loads(out)


# ----------------------------------------------------------------------------- calibration files

MATRIX = st.lists(st.lists(ODD_SCALARS, min_size=0, max_size=4), min_size=0, max_size=4)


@fuzz("calibration")
@given(
    st.one_of(
        st.fixed_dictionaries({"T_image_twin": MATRIX}, optional={"kind": ODD_SCALARS, "tre_mm": ODD_SCALARS}),
        st.fixed_dictionaries(
            {
                "T_image_twin": st.lists(
                    st.lists(st.floats(-1e4, 1e4, allow_nan=False), min_size=3, max_size=3), min_size=3, max_size=3
                )
            }
        ),
        ODD_VALUES,
        st.binary(max_size=40),
    )
)
def test_fuzzed_calibration_files(tmp_path_factory: pytest.TempPathFactory, data: Any) -> None:
    p = tmp_path_factory.mktemp("cal") / "cal.json"
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_text(json.dumps(data), encoding="utf-8")
    try:
        cal = load_calibration(p)
    except CalibrationError as exc:
        assert str(p) in str(exc)
        return
    T = cal.T_image_twin
    assert T.shape == (3, 3) and np.all(np.isfinite(T))
    uv = cal.twin_to_image(np.array([[0.0, 0.0], [10.0, 5.0]]))
    assert np.all(np.isfinite(uv))


# ----------------------------------------------------------------------------- frames


@st.composite
def image_files(draw: Any) -> tuple[str, bytes]:
    kind = draw(st.sampled_from(["array", "truncated", "garbage", "header", "empty"]))
    suffix = draw(st.sampled_from([".png", ".jpg", ".tiff", ".bmp", ".pgm"]))
    if kind == "header":
        w = draw(st.sampled_from([1, 16, 100_000, 2**31 - 1, 5000]))
        h = draw(st.sampled_from([1, 2, 100_000, 5000, 480]))
        return ".png", png_claiming(w, h)
    if kind == "garbage":
        return suffix, draw(st.binary(min_size=1, max_size=300))
    if kind == "empty":
        return suffix, b""
    h = draw(st.integers(1, 96))
    w = draw(st.integers(1, 96))
    dtype = draw(st.sampled_from(["uint8", "uint16", "float32"]))
    fill = draw(st.sampled_from(["noise", "constant", "nan", "inf", "bead"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    img = rng.uniform(0, 255, (h, w))
    if fill == "constant":
        img[:] = 128
    elif fill == "nan":
        img[rng.uniform(size=(h, w)) < 0.5] = np.nan
    elif fill == "inf":
        img.flat[0] = np.inf
    elif fill == "bead":
        img[:] = 200
        cv2.circle(img, (w // 2, h // 2), max(1, min(h, w) // 6), 60, -1)
    if dtype != "float32":
        img = np.nan_to_num(img, nan=0, posinf=255).astype(dtype)
        suffix = suffix if dtype == "uint8" or suffix in (".png", ".tiff", ".pgm") else ".png"
    else:
        img = img.astype(np.float32)
        suffix = ".tiff"
    ok, buf = cv2.imencode(suffix, img)
    if not ok:
        return ".png", b"\x89PNG not really"
    data = buf.tobytes()
    if kind == "truncated":
        data = data[: draw(st.integers(1, max(1, len(data) - 1)))]
    return suffix, data


@fuzz("frame")
@given(image_files())
def test_fuzzed_frames_are_read_or_refused(tmp_path_factory: pytest.TempPathFactory, f: tuple[str, bytes]) -> None:
    suffix, data = f
    p = tmp_path_factory.mktemp("img") / f"frame{suffix}"
    p.write_bytes(data)
    try:
        with time_bound():
            img = read_image(p)
    except FrameError as exc:
        assert str(p) in str(exc)
        event("refused")
        return
    event("read")
    assert img.ndim == 2 and img.size > 0


@fuzz("detect")
@given(image_files(), st.sampled_from(["learned", "classical"]), st.sampled_from(["4", "8", "0.1", "nan", "300"]))
def test_fuzzed_detect(tmp_path_factory: pytest.TempPathFactory, f: tuple[str, bytes], det: str, r: str) -> None:
    suffix, data = f
    p = tmp_path_factory.mktemp("det") / f"frame{suffix}"
    p.write_bytes(data)
    argv = ["detect", str(p), "--detector", det, "--radius-px", r, "--json"]
    code, out, err = cli(argv)
    assert_clean(code, err, argv)
    if code == 0:
        d = json.loads(out)
        assert "confidence" in d


# ----------------------------------------------------------------------------- meshes


@st.composite
def mesh_files(draw: Any) -> tuple[str, bytes]:
    kind = draw(st.sampled_from(["random", "perturbed", "open", "inverted", "duplicated", "garbage", "flat"]))
    fmt = draw(st.sampled_from(["stl", "obj", "ply", "off"]))
    event(f"mesh {kind}")
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    if kind == "garbage":
        return fmt, draw(st.binary(min_size=0, max_size=400))
    if kind == "random":
        n = draw(st.integers(3, 40))
        v = rng.normal(0, 10, (n, 3))
        faces = rng.integers(0, n, (draw(st.integers(1, 60)), 3))
        m = trimesh.Trimesh(v, faces, process=False)
    else:
        r = draw(st.sampled_from([0.5, 3.0, 20.0]))
        m = trimesh.creation.cylinder(radius=r, height=draw(st.sampled_from([5.0, 40.0])), sections=16)
        if kind == "perturbed":
            m.vertices += rng.normal(0, draw(st.sampled_from([0.01, 0.3])) * r, m.vertices.shape)
        elif kind == "open":
            keep = np.abs(m.face_normals[:, 2]) < 0.5
            m = trimesh.Trimesh(m.vertices, m.faces[keep], process=False)
        elif kind == "inverted":
            m.invert()
        elif kind == "duplicated":
            m = trimesh.util.concatenate([m, m.copy()])
        elif kind == "flat":
            m.vertices[:, 2] = 0.0
    try:
        data = m.export(file_type=fmt)
    except Exception:  # noqa: BLE001 - a mesh the writer refuses: garbage instead
        data = b"solid nothing\nendsolid\n"
    return fmt, data if isinstance(data, bytes) else str(data).encode()


@fuzz("mesh")
@given(mesh_files())
def test_fuzzed_meshes_are_prepared_or_refused(tmp_path_factory: pytest.TempPathFactory, f: tuple[str, bytes]) -> None:
    fmt, data = f
    p = tmp_path_factory.mktemp("mesh") / f"lumen.{fmt}"
    p.write_bytes(data)
    try:
        with time_bound():
            lm = prepare_lumen(read_mesh(p), source=p.name)
    except MeshError as exc:
        assert p.name in str(exc)
        event("refused")
        return
    event("prepared")
    assert lm.mesh.is_watertight and lm.mesh.volume > 0


@fuzz("mesh_cli")
@given(mesh_files(), st.sampled_from(["centerline", "plan"]))
def test_fuzzed_meshes_through_the_cli(
    tmp_path_factory: pytest.TempPathFactory, f: tuple[str, bytes], cmd: str
) -> None:
    fmt, data = f
    d = tmp_path_factory.mktemp("meshcli")
    p = d / f"lumen.{fmt}"
    p.write_bytes(data)
    argv = [cmd, str(p), "--json"]
    if cmd == "plan":
        argv += ["--start", "0,0,-10", "--goal", "0,0,10"]
    code, out, err = cli(argv)
    event(f"{cmd} exit {code}")
    assert_clean(code, err, argv)
    if code in (0, 3):
        json.loads(out)


# ----------------------------------------------------------------------------- command-line arguments

NUMBER_TEXT = st.one_of(
    st.sampled_from(["0", "-1", "nan", "inf", "-inf", "1e308", "0.0001", "abc", "", "1,2", "5"]),
    st.floats(allow_nan=False, allow_infinity=False, width=32).map(lambda x: f"{x:g}"),
)
POINT_TEXT = st.one_of(
    st.sampled_from(["START", "END", "NOPE", "-40,0,0", "0,0,0", "nan,0,0", "1,2", "1e9,0,0", "-1e-3,2,3"]),
    st.tuples(NUMBER_TEXT, NUMBER_TEXT, NUMBER_TEXT).map(",".join),
)
WORLD_TEXT = st.sampled_from(["straight-v1", "maze-v1", "no-such-world", "/nonexistent/w", "."])


@st.composite
def command_lines(draw: Any, out_dir: Path) -> list[str]:
    cmd = draw(st.sampled_from(["plan", "centerline", "detect", "show", "worlds", "sim", "track", "bench-list"]))
    if cmd == "plan":
        argv = ["plan", draw(WORLD_TEXT), "--start", draw(POINT_TEXT), "--goal", draw(POINT_TEXT)]
        if draw(st.booleans()):
            argv += ["--margin", draw(NUMBER_TEXT)]
        if draw(st.booleans()):
            argv += ["--robot-diameter", draw(NUMBER_TEXT)]
    elif cmd == "centerline":
        argv = ["centerline", draw(st.sampled_from(["straight-v1", "nope.stl", str(out_dir)]))]
    elif cmd == "detect":
        argv = ["detect", draw(st.sampled_from(["nope.png", str(out_dir)])), "--radius-px", draw(NUMBER_TEXT)]
    elif cmd == "show":
        argv = ["show", draw(WORLD_TEXT)]
        if draw(st.booleans()):
            argv += ["--html", str(out_dir / draw(st.sampled_from(["a.html", "missing/b.html"])))]
    elif cmd == "sim":
        argv = ["sim", draw(WORLD_TEXT), "--script", draw(st.sampled_from(["nope.toml", str(out_dir)]))]
        argv += ["--seed", draw(NUMBER_TEXT), "--out", str(out_dir / "traj.csv")]
    elif cmd == "track":
        argv = ["track", draw(st.sampled_from(["camera:-1", "camera:x", "nope.mp4", str(out_dir)]))]
        argv += ["--world", draw(WORLD_TEXT), "--fps", draw(NUMBER_TEXT), "--out", str(out_dir / "t.csv")]
    elif cmd == "bench-list":
        argv = ["bench", "list"]
    else:
        argv = ["worlds"]
    if draw(st.booleans()):
        argv.append("--json")
    if draw(st.integers(0, 9)) == 0:
        argv.append(draw(st.sampled_from(["--bogus", "--json=1", "-x"])))
    return argv


# A fresh folder per session (a file left by an earlier session must not pass for this one's).
FUZZ_OUT = Path(tempfile.mkdtemp(prefix="autonav-fuzz-out-"))


@pytest.fixture(scope="module", autouse=True)
def _remove_fuzz_out() -> Iterator[None]:
    yield
    shutil.rmtree(FUZZ_OUT, ignore_errors=True)


@fuzz("cli")
@given(command_lines(FUZZ_OUT))
def test_fuzzed_command_lines(argv: list[str]) -> None:
    FUZZ_OUT.mkdir(exist_ok=True)
    code, out, err = cli(argv)
    event(f"{argv[0]} exit {code}")
    assert_clean(code, err, argv)
    assert_no_partial_files(FUZZ_OUT)
    if code == 0 and "--json" in argv and argv[0] != "bench":
        json.loads(out.strip().splitlines()[-1])
    html = FUZZ_OUT / "a.html"
    if html.exists():
        assert html.read_text(encoding="utf-8").rstrip().endswith("</html>")


@fuzz("run")
@given(
    st.sampled_from(["straight-v1", "maze-v1", "nope"]),
    st.sampled_from(["0.3", "0.6", "nan", "-1", "0"]),
    st.sampled_from(["truth", "xray"]),
    st.one_of(st.none(), st.sampled_from(["drop=0.5", "hide_s=1", "dorp=1", "drop=nan", "drop=2"])),
    st.one_of(st.none(), NUMBER_TEXT),
    st.one_of(st.none(), st.sampled_from(["END", "NOPE", "END,END", ""])),
)
def test_fuzzed_runs(world: str, max_time: str, perception: str, faults: str | None, pps: str | None, goal: str | None):
    FUZZ_OUT.mkdir(exist_ok=True)
    argv = ["run", world, "--max-time", max_time, "--perception", perception, "--json"]
    if faults is not None:
        argv += ["--faults", faults]
    if pps is not None:
        argv += ["--pps", pps]
    if goal is not None:
        argv += ["--goal", goal]
    code, out, err = cli(argv)
    event(f"exit {code}")
    assert_clean(code, err, argv)
    if code in (0, 4):
        s = json.loads(out)
        assert s["commands_beyond_limits"] == 0 and s["lost_stops_missed"] == 0
        assert s["wall_penetrations"] == 0
