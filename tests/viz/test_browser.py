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
    from autonav.viz.meshcat_twin import TwinSink, TwinView

    w = worlds["branch-v1"]
    with TwinView(w) as empty:
        empty.vis["world"].delete()  # meshcat's background only
        (tmp_path / "blank.html").write_text(empty.static_html())
    blank = _screenshot((tmp_path / "blank.html").as_uri(), tmp_path / "blank.png", tmp_path / "profile-blank")
    sink = TwinSink(w)
    try:
        run_episode(w, RunSettings(goal="END_B2", seed=0, max_time_s=0.5, perception="truth"), sinks=[sink])
        a = _screenshot(sink.url, tmp_path / "a.png", tmp_path / "profile-a")
        run_episode(w, RunSettings(goal="END_B2", seed=0, max_time_s=6.0, perception="truth"), sinks=[sink])
        b = _screenshot(sink.url, tmp_path / "b.png", tmp_path / "profile-b")
    finally:
        sink.view.close()
    # Drawn: against meshcat's empty page (its blue gradient matched the lumen's colour test even
    # when the view was blank), the twin, its route and the X-ray panel cover a good share.
    assert _drawn(a, blank).mean() > 0.05, "the twin was not drawn"
    diff = np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 40
    assert 20 < diff.sum() < 0.2 * diff.size, "the robot did not move on screen (or everything changed)"


def _drawn(img: np.ndarray, blank: np.ndarray) -> np.ndarray:
    """Pixels that differ from meshcat's empty page (its background gradient)."""
    return np.abs(img.astype(int) - blank.astype(int)).max(axis=2) > 30


@pytest.mark.skipif(
    CHROMIUM is None and os.environ.get("AUTONAV_REQUIRE_BROWSER") != "1", reason="chromium not installed"
)
def test_every_world_page_is_framed_on_its_phantom(worlds, tmp_path):
    """``show --html``: the phantom fills a good share of the view, centred (the aorta page was blank)."""
    from autonav.viz.meshcat_twin import TwinView

    pages = {}
    with TwinView(worlds["straight-v1"]) as view:
        view.vis["world"].delete()  # an empty page: meshcat's background only
        (tmp_path / "blank.html").write_text(view.static_html())
    blank = _screenshot((tmp_path / "blank.html").as_uri(), tmp_path / "blank.png", tmp_path / "p-blank")
    for wid, w in worlds.items():
        with TwinView(w) as view:
            p = tmp_path / f"{wid}.html"
            p.write_text(view.static_html())
        pages[wid] = _drawn(_screenshot(p.as_uri(), tmp_path / f"{wid}.png", tmp_path / f"p-{wid}"), blank)
    for wid, drawn in pages.items():
        h, w = drawn.shape
        drawn[:30, w // 2 :] = False  # meshcat's "Open Controls" bar
        ys, xs = np.nonzero(drawn)
        assert drawn.mean() > 0.02, f"{wid}: the phantom covers {drawn.mean():.1%} of the view"
        span_x, span_y = (xs.max() - xs.min()) / w, (ys.max() - ys.min()) / h
        assert max(span_x, span_y) > 0.5, f"{wid}: the phantom spans only {span_x:.0%} x {span_y:.0%} of the view"
        cx, cy = 0.5 * (xs.max() + xs.min()) / w, 0.5 * (ys.max() + ys.min()) / h
        assert abs(cx - 0.5) < 0.15 and abs(cy - 0.5) < 0.15, f"{wid}: off centre ({cx:.2f}, {cy:.2f})"
