"""Every case of the edges issue, run as a user would: the command and what it gives now.

Run: ``python experiments/bad_input_cases.py`` (about a minute). Builds each bad input in a
temporary folder (a PNG whose header claims 100000 x 100000 px, a truncated JPEG, all-NaN TIFFs,
zero and NaN calibration matrices, worlds with a 100000 px image, a 1e6 pps pulse rate,
``handedness = true`` and numbers as truth pieces, an inverted mesh, an OBJ with a missing
material), runs ``autonav`` on it in a subprocess, and prints the exit status and the last line
of stderr (or stdout). Signals: SIGINT 1 s into ``run --record``, Ctrl-C to the process group
and SIGTERM with the live twin, and whether the twin's port is still open afterwards.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import trimesh

from autonav.world import worlds_dir

AUTONAV = [sys.executable, "-m", "autonav"]


def _png_header(p: Path, w: int, h: int) -> None:
    def chunk(t: bytes, d: bytes) -> bytes:
        return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    p.write_bytes(
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 99)) + chunk(b"IEND", b"")
    )


def _world(d: Path, name: str, edit: str, new: str) -> Path:
    dst = d / name
    shutil.copytree(worlds_dir() / "maze-v1", dst)
    toml = dst / "world.toml"
    text = toml.read_text()
    if edit.startswith("^"):  # replace the line that starts with the key
        key = edit[1:]
        text = "\n".join(new if ln.startswith(key) else ln for ln in text.splitlines()) + "\n"
    else:
        text = text.replace(edit, new, 1)
    toml.write_text(text)
    return dst


def build(d: Path) -> dict[str, Path]:
    img = np.full((480, 640), 200, np.uint8)
    cv2.circle(img, (300, 200), 8, 60, -1)
    f = {"bead": d / "bead.png", "huge": d / "huge.png", "big": d / "big.png"}
    cv2.imwrite(str(f["bead"]), img)
    _png_header(f["huge"], 100_000, 100_000)
    _png_header(f["big"], 10_000, 10_000)
    ok, buf = cv2.imencode(".jpg", img)
    f["trunc"] = d / "trunc.jpg"
    f["trunc"].write_bytes(buf.tobytes()[: len(buf) // 2])
    f["nan"] = d / "nan"
    f["nan"].mkdir()
    for i in range(3):
        cv2.imwrite(str(f["nan"] / f"f{i}.tiff"), np.full((64, 64), np.nan, np.float32))
    f["zero"] = d / "zero.json"
    f["zero"].write_text('{"T_image_twin": [[0,0,0],[0,0,0],[0,0,0]]}')
    f["nancal"] = d / "nancal.json"
    f["nancal"].write_text('{"T_image_twin": [[NaN,0,0],[0,1,0],[0,0,1]]}')
    f["w_img"] = _world(d, "w_img", "^image_size_px =", "image_size_px = [100000, 100000]")
    f["w_pps"] = _world(d, "w_pps", "^pulse_rate_pps =", "pulse_rate_pps = 1e6")
    f["w_hand"] = _world(d, "w_hand", "[robot]\n", "[robot]\nhandedness = true\n")
    w = _world(d, "w_truth", "", "")
    text = (w / "world.toml").read_text()
    (w / "world.toml").write_text(text[: text.index("[[truth.centerline]]")] + "[truth]\ncenterline = [1, 2, 3]\n")
    f["w_truth"] = w
    tube = trimesh.creation.cylinder(radius=5, height=40, sections=32)
    f["tube"] = d / "tube.stl"
    tube.export(f["tube"])
    inv = tube.copy()
    inv.invert()
    f["inverted"] = d / "inverted.stl"
    inv.export(f["inverted"])
    f["obj"] = d / "tube.obj"
    f["obj"].write_text("mtllib missing.mtl\nusemtl nothing\n" + str(tube.export(file_type="obj")))
    return f


def run(args: list[str], timeout: float = 300) -> tuple[int, str]:
    p = subprocess.run([*AUTONAV, *args], capture_output=True, text=True, timeout=timeout)
    tail = (p.stderr.strip() or p.stdout.strip()).splitlines()
    return p.returncode, (tail[-1] if tail else "")[:160]


def signal_case(args: list[str], sig: int, group: bool, wait: str | None, delay: float = 0.0) -> tuple[int, str]:
    p = subprocess.Popen(
        [*AUTONAV, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    seen = ""
    if wait:
        assert p.stderr is not None
        while wait not in seen:
            ch = p.stderr.read(1)
            if not ch:
                break
            seen += ch
    time.sleep(delay)
    if group:
        os.killpg(p.pid, sig)
    else:
        p.send_signal(sig)
    out, err = p.communicate(timeout=120)
    m = re.search(r"127\.0\.0\.1:(\d+)/static", seen + err + out)
    port = "no server"
    if m:
        try:
            with socket.create_connection(("127.0.0.1", int(m.group(1))), timeout=1):
                port = f"port {m.group(1)} STILL OPEN"
        except OSError:
            port = f"port {m.group(1)} closed"
    reason = re.search(r'"reason":"([^"]*)"', out)
    tb = "traceback" if "Traceback" in err else "no traceback"
    return p.returncode, f"{tb}; reason {reason.group(1) if reason else '-'}; {port}"


def main() -> int:
    d = Path(tempfile.mkdtemp(prefix="autonav-bad-"))
    f = build(d)
    cases = [
        ["detect", str(f["bead"]), "--radius-px", "0"],
        ["detect", str(f["bead"]), "--radius-px", "nan", "--detector", "classical"],
        ["detect", str(f["bead"]), "--radius-px", "inf"],
        ["detect", str(f["huge"])],
        ["detect", str(f["big"])],
        ["detect", str(f["trunc"])],
        ["show", str(f["w_img"])],
        ["show", str(f["w_pps"])],
        ["run", str(f["w_pps"]), "--perception", "truth"],
        ["show", str(f["w_hand"])],
        ["show", str(f["w_truth"])],
        ["track", str(f["nan"]), "--world", "maze-v1", "--fps", "0"],
        ["track", str(f["nan"]), "--world", "maze-v1"],
        ["track", str(f["bead"]), "--world", "maze-v1", "--calib", str(f["zero"])],
        ["track", str(f["bead"]), "--world", "maze-v1", "--calib", str(f["nancal"])],
        ["track", "camera:-1", "--world", "maze-v1"],
        ["run", "maze-v1", "--max-time", "nan"],
        ["plan", str(f["tube"]), "--start", "0,0,-10", "--goal", "0,0,10", "--robot-diameter", "20", "--margin", "nan"],
        ["run", "straight-v1", "--video", "/nonexistent/out.mp4"],
        ["centerline", str(f["inverted"])],
        ["centerline", str(f["obj"])],
        ["plan", "maze-v1", "--start", "-40,0,0", "--goal", "END"],
        ["plan", "branch-v1", "--start", "104,-24.4,0", "--goal", "108.497,-28,0"],  # negative y, inside B3
    ]
    for args in cases:
        code, last = run(args)
        shown = " ".join(a.replace(str(d), "$TMP") for a in args)
        print(f"autonav {shown}\n    -> exit {code}: {last.replace(str(d), '$TMP')}")
    signals = [
        (["run", "straight-v1", "--record", str(d / "r.html"), "--json"], signal.SIGINT, False, None, 1.0),
        (
            ["run", "straight-v1", "--goal", "END,LEFT", "--view", "--json", "--progress"],
            signal.SIGINT,
            True,
            "simulated",
            0.0,
        ),
        (
            ["run", "straight-v1", "--goal", "END,LEFT", "--view", "--json", "--progress"],
            signal.SIGTERM,
            False,
            "simulated",
            0.0,
        ),
        (
            ["run", "straight-v1", "--goal", "END,LEFT", "--record", str(d / "t.html"), "--json", "--progress"],
            signal.SIGTERM,
            False,
            "simulated",
            0.0,
        ),
    ]
    for args, sig, group, wait, delay in signals:
        code, what = signal_case(args, sig, group, wait, delay)
        to = "the process group" if group else "the process"
        when = f"{delay:g} s after start" if wait is None else "once the loop runs"
        shown = " ".join(a.replace(str(d), "$TMP") for a in args)
        print(f"{signal.Signals(sig).name} to {to} {when}: autonav {shown}\n    -> exit {code}: {what}")
    rec = d / "r.html"
    print(f"recording after SIGINT at 1 s: {'written' if rec.is_file() else 'none'}")
    shutil.rmtree(d, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
