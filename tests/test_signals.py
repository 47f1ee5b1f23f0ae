"""SIGINT and SIGTERM: the magnet stops, the summary and recordings are written, no server is left.

Runs the real command in a subprocess (its own session, SIGINT restored to the default a shell
background job would have ignored) and signals it once the loop runs.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")


def start(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "autonav", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: killpg reaches it and its children only
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


def wait_for(p: subprocess.Popen[str], text: str) -> str:
    assert p.stderr is not None
    seen = ""
    while text not in seen:
        ch = p.stderr.read(1)
        assert ch, f"ended before {text!r}: {seen}"
        seen += ch
    return seen


def port_of(stderr: str) -> int:
    m = re.search(r"listening on http://127\.0\.0\.1:(\d+)/", stderr)
    assert m, stderr
    return int(m.group(1))


def closed(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            return False
    except OSError:
        return True


def test_sigterm_stops_the_magnet_writes_the_recording_and_ends_the_server(tmp_path: Path) -> None:
    rec = tmp_path / "run.html"
    p = start(["run", "straight-v1", "--goal", "END,LEFT", "--record", str(rec), "--json", "--progress"])
    seen = wait_for(p, "simulated")
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 143, seen + err
    assert "Traceback" not in err
    s = json.loads(out)
    assert s["reason"] == "interrupted" and s["safety_events"][-1].endswith("stop: interrupted (SIGTERM)")
    assert s["record"] == str(rec) and rec.read_text(encoding="utf-8").rstrip().endswith("</html>")
    assert not [q for q in tmp_path.iterdir() if ".part" in q.name]
    assert closed(port_of(seen))


def test_ctrl_c_to_the_process_group_with_the_live_twin(tmp_path: Path) -> None:
    p = start(["run", "straight-v1", "--goal", "END,LEFT", "--view", "--json", "--progress"])
    seen = wait_for(p, "simulated")
    os.killpg(p.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, seen + err
    assert "Traceback" not in err and "ZMQError" not in err
    s = json.loads(out)
    assert s["reason"] == "interrupted" and s["safety_events"][-1].endswith("stop: interrupted (Ctrl-C)")
    assert closed(port_of(seen))  # not kept serving after an interrupted run


def test_a_signal_during_set_up_still_reports(tmp_path: Path) -> None:
    rec = tmp_path / "run.html"
    p = start(["run", "maze-v1", "--record", str(rec), "--json"])
    seen = wait_for(p, "/static/\n")  # the twin is up; the episode is being built
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 143, seen + err
    assert "Traceback" not in err
    s = json.loads(out)
    assert s["reason"] == "interrupted" and s["success"] is False
    if s["frames"] == 0:  # stopped before the loop: the scene so far is recorded all the same
        assert "set-up" in s["detail"]
    assert s["record"] == str(rec) and rec.read_text(encoding="utf-8").rstrip().endswith("</html>")
    assert closed(port_of(seen))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_server_dies_with_its_parent_even_on_sigkill() -> None:
    import time

    p = start(["show", "maze-v1", "--view"])
    seen = wait_for(p, "/static/\n")
    port = port_of(seen)
    p.kill()
    p.wait(timeout=30)
    for _ in range(50):  # the server gets SIGTERM from the kernel when its parent dies
        if closed(port):
            break
        time.sleep(0.1)
    assert closed(port)
