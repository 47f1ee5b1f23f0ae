"""The operator page in headless Chromium, driven as a person would: keys pressed and released.

Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: no port
is opened). ``.ci/run`` installs Chromium and sets AUTONAV_REQUIRE_BROWSER=1, so there the
test cannot skip.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from autonav.assist.arbiter import AssistArbiter, AssistSettings
from autonav.assist.web import WebOperator
from autonav.messages import DesiredMotion, Estimate
from tests.helpers import CHROMIUM_FLAGS

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None and os.environ.get("AUTONAV_REQUIRE_BROWSER") != "1", reason="chromium not installed"
)


class Browser:
    """Headless Chromium with one page, spoken to over the DevTools pipe (fds 3 and 4)."""

    def __init__(self, profile: Path) -> None:
        r_cmd, w_cmd = os.pipe()  # we write commands; Chromium reads fd 3
        r_ev, w_ev = os.pipe()  # Chromium writes fd 4; we read
        args = [
            CHROMIUM or "chromium",
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            "--remote-debugging-pipe",
            "about:blank",
        ]

        # bash puts the pipe ends on the fds Chromium reads and writes (3 and 4; dash takes one digit only).
        wrapped = ["bash", "-c", f'exec "$0" "$@" 3<&{r_cmd} 4>&{w_ev}', *args]
        self.proc = subprocess.Popen(
            wrapped, pass_fds=(r_cmd, w_ev), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        os.close(r_cmd)
        os.close(w_ev)
        self.w, self.r = w_cmd, r_ev
        self.buf = b""
        self.n = 0
        self.session: str | None = None

    def call(self, method: str, params: dict[str, Any] | None = None, session: bool = True) -> dict[str, Any]:
        self.n += 1
        msg: dict[str, Any] = {"id": self.n, "method": method, "params": params or {}}
        if session and self.session:
            msg["sessionId"] = self.session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in self.buf:
                chunk = os.read(self.r, 1 << 16)
                if not chunk:
                    raise RuntimeError("chromium closed the pipe")
                self.buf += chunk
            raw, self.buf = self.buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self.n:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def open(self, url: str) -> None:
        target = self.call("Target.createTarget", {"url": url}, session=False)["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True}, session=False)[
            "sessionId"
        ]
        self.call("Page.enable")
        self.call("Page.bringToFront")
        # A headless page may lose focus, and the page releases the deadman on blur (as it
        # should for a person): keep it focused as a page in front of its user is.
        self.call("Emulation.setFocusEmulationEnabled", {"enabled": True})

    def js(self, expr: str) -> Any:
        return self.call("Runtime.evaluate", {"expression": expr, "returnByValue": True})["result"].get("value")

    def key(self, kind: str, key: str, code: str, vk: int) -> None:
        self.call("Input.dispatchKeyEvent", {"type": kind, "key": key, "code": code, "windowsVirtualKeyCode": vk})

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(timeout=10)
        os.close(self.w)
        os.close(self.r)


def _until(cond: Callable[[], Any], timeout_s: float = 15.0) -> Any:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = cond()
        if v:
            return v
        time.sleep(0.02)  # the page and the server run on their own clocks
    raise AssertionError("condition not met in time")


@pytest.fixture
def page(branch_map, tmp_path):
    op = WebOperator(timeout_s=0.3)
    arb = AssistArbiter(branch_map, AssistSettings(), 0.75)
    op.attach(arb)
    b = Browser(tmp_path / "profile")
    try:
        b.open(op.url)
        # Not the blank page the tab opens with: the operator page, loaded, its script running.
        _until(
            lambda: b.js(
                f"location.href === {json.dumps(op.url)} && document.readyState === 'complete' && typeof keys === 'object'"
            )
        )
        yield op, arb, b
    finally:
        b.close()
        op.close()


def _frame(op, arb, t):
    cmd = op.poll(t)
    est = Estimate(t, np.array([30.0, 0.0, 0.0]), np.zeros(3), np.eye(3) * 0.01)
    return arb(DesiredMotion(t, np.array([6.0, 0.0, 0.0])), est, cmd, t), cmd


def test_keys_drive_the_deadman_and_release_stops_at_the_next_frame(page):
    op, arb, b = page
    b.key("keyDown", " ", "Space", 32)
    b.key("keyDown", "w", "KeyW", 87)
    # Holding Space and W: the page sends +y at the page's speed (8 mm/s, the limit) with the deadman.
    cmd = _until(lambda: (c := op.poll(0.0)) is not None and c.deadman and c.velocity_mm_s[1] > 7.9 and c)
    assert np.allclose(cmd.velocity_mm_s, [0.0, 8.0, 0.0])
    m, _ = _frame(op, arb, 0.1)
    assert m.status.name == "OK"
    b.key("keyUp", " ", "Space", 32)
    # The release goes out at once (not on the 30 Hz repeat): the next frame holds.
    released = _until(lambda: (c := op.poll(0.2)) is not None and not c.deadman and c, timeout_s=2.0)
    assert not released.deadman
    m, _ = _frame(op, arb, 0.2)
    assert m.status.name == "HOLD" and not np.any(m.velocity_mm_s)


def test_page_shows_the_posterior_and_switches_mode(page):
    op, arb, b = page
    b.key("keyDown", " ", "Space", 32)
    b.key("keyDown", "d", "KeyD", 68)  # +x: along the trunk, toward END_B2 and END_B3 alike
    _until(lambda: (c := op.poll(0.0)) is not None and c.deadman)
    for i in range(30):
        _frame(op, arb, 0.1 + i / 15.0)
    text = _until(lambda: (t := b.js("document.getElementById('post').innerText")) and "END_B3" in t and t)
    assert "END_B2" in text and "%" in text
    assert "END_B1 (too narrow" in b.js("document.getElementById('closed').innerText")
    assert b.js("document.querySelector('button[data-mode=assist]').className") == "on"
    b.js("document.querySelector('button[data-mode=teleop]').click()")
    _until(lambda: arb._pending.get("mode") == "teleop")
    _frame(op, arb, 3.0)
    assert arb.mode == "teleop"
    _until(lambda: b.js("document.querySelector('button[data-mode=teleop]').className") == "on")


def test_a_person_at_the_page_drives_the_robot_and_the_run_is_recorded(branch, tmp_path):
    """A real-time run with the page as its input: Space + D held for 2 s, then released."""
    import csv
    import threading

    from autonav.assist.run import AssistRunSettings, run_assist
    from autonav.episode.loop import RealTimeClock
    from autonav.episode.spec import SinksSpec
    from autonav.runner import RunSettings
    from autonav.viz.sinks import make_sinks

    html, log_csv = tmp_path / "run.html", tmp_path / "run.csv"
    op = WebOperator(timeout_s=0.3)
    sinks, twin = make_sinks(SinksSpec(record=str(html)), branch)
    b = Browser(tmp_path / "profile")
    out: dict[str, Any] = {}
    settings = AssistRunSettings(
        mode="teleop", goal="END_B2", run=RunSettings(seed=0, perception="truth", max_time_s=4.0)
    )

    def run() -> None:
        out["summary"] = run_assist(branch, settings, op, sinks, clock=RealTimeClock(), log_csv=str(log_csv))[0]

    th = threading.Thread(target=run)
    try:
        b.open(op.url)
        _until(lambda: b.js(f"location.href === {json.dumps(op.url)} && typeof keys === 'object'"))
        th.start()
        _until(lambda: op.state_json()["mode"] == "teleop", timeout_s=60.0)  # the run has started
        # D first, then the deadman: the page samples its keys every animation frame, so Space
        # sent first can reach the run for a frame before D does (a held frame commanding 0).
        b.key("keyDown", "d", "KeyD", 68)
        _until(lambda: b.js("keys.has('d')"))
        b.key("keyDown", " ", "Space", 32)
        time.sleep(2.0)  # a person holding the keys for 2 s of the run's real time
        b.key("keyUp", " ", "Space", 32)
        th.join(timeout=60.0)
    finally:
        b.close()
        op.close()
        if twin is not None:
            twin.view.close()
    assert not th.is_alive() and out["summary"]["reason"] == "goal not reached in 4 s"
    rows = list(csv.DictReader(log_csv.open()))
    held = [r for r in rows if r["deadman"] == "1"]
    assert len(held) >= 15  # about 2 s at 15 frames/s
    assert all(float(r["operator_x_mm_s"]) == pytest.approx(8.0) for r in held)  # D at the page's 8 mm/s
    moved = float(held[-1]["truth_x_mm"]) - float(held[0]["truth_x_mm"])
    assert moved > 5.0  # the robot went along +x in the twin
    # Released: the first frame without the deadman commands nothing (the magnet holds there).
    k = rows.index(held[-1]) + 1
    assert k < len(rows) and rows[k]["deadman"] == "0"
    assert all(float(rows[k][f"command_{a}_mm_s"]) == 0.0 for a in "xyz")
    assert html.is_file() and b'id="autonav-replay"' in html.read_bytes()
