"""The live twin in a real browser: headless Chromium renders meshcat's WebGL scene.

Chromium comes from Debian's packages (``.ci/run`` installs it and sets
AUTONAV_REQUIRE_BROWSER=1, so there the test cannot skip).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from autonav.runner import RunSettings, run_episode

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _screenshot(url: str, out: Path, profile: Path) -> np.ndarray:
    cmd = [
        CHROMIUM or "chromium",
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        "--disable-quic",
        f"--user-data-dir={profile}",
        "--window-size=800,600",
        "--virtual-time-budget=10000",
        f"--screenshot={out}",
        url,
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and out.is_file(), r.stderr[-2000:]
    img = cv2.imread(str(out))
    assert img is not None
    return img


@pytest.mark.skipif(
    CHROMIUM is None and os.environ.get("AUTONAV_REQUIRE_BROWSER") != "1", reason="chromium not installed"
)
def test_live_twin_draws_and_follows_the_robot(worlds, tmp_path):
    from autonav.viz.meshcat_twin import TwinSink

    w = worlds["branch-v1"]
    sink = TwinSink(w)
    try:
        run_episode(w, RunSettings(goal="END_B2", seed=0, max_time_s=0.5, perception="truth"), sinks=[sink])
        a = _screenshot(sink.url, tmp_path / "a.png", tmp_path / "profile-a")
        run_episode(w, RunSettings(goal="END_B2", seed=0, max_time_s=6.0, perception="truth"), sinks=[sink])
        b = _screenshot(sink.url, tmp_path / "b.png", tmp_path / "profile-b")
    finally:
        sink.view.close()
    # Not blank: meshcat's background is a smooth gradient; the twin adds structure and colour.
    assert a.std() > 20
    lumen = np.all(np.abs(a.astype(int) - [0xDE, 0x8D, 0x3A]) < 60, axis=2)  # BGR of the lumen colour, lit
    assert lumen.mean() > 0.002, "the lumen mesh was not drawn"
    diff = np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 40
    assert 20 < diff.sum() < 0.2 * diff.size, "the robot did not move on screen (or everything changed)"
