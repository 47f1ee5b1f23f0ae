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
from tests.helpers import CHROMIUM_FLAGS

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _screenshot(url: str, out: Path, profile: Path) -> np.ndarray:
    cmd = [
        CHROMIUM or "chromium",
        *CHROMIUM_FLAGS,
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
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


# meshcat's camera: a 75 degree vertical field of view, looking straight down at the origin.
FOV_Y_DEG = 75.0
GOALS = {"straight-v1": None, "branch-v1": "END_B2", "maze-v1": None, "aorta-v1": "ILIAC_A"}


class _Truths:
    """A sink that keeps the truth each frame showed: (time s, robot position mm)."""

    def __init__(self) -> None:
        self.at: list[tuple[float, np.ndarray]] = []

    def start(self, world, route, calibration) -> None:
        pass

    def frame(self, rec) -> None:
        truth = rec.frame_truth or rec.truth
        self.at.append((rec.step.time_s, np.asarray(truth.robot_position_mm, float).copy()))

    def close(self, summary) -> None:
        pass


def _project(p_mm: np.ndarray, offset_m: np.ndarray, height_m: float, shape: tuple[int, ...]) -> tuple[float, float]:
    """Pixel (u, v) of a twin point in the replay's top view (+x right, +y up)."""
    h, w = shape[:2]
    f = 0.5 * h / np.tan(np.radians(0.5 * FOV_Y_DEG))
    x, y, z = np.asarray(p_mm, float) * 1e-3 + offset_m
    d = height_m - z
    return 0.5 * w + f * x / d, 0.5 * h - f * y / d


def _best_panel_match(shot: np.ndarray, frames: list) -> int:
    """Index of the replay frame that the page's X-ray panel (bottom left) shows.

    The panel's displayed width is found on the first frame (the frames' bright borders match
    at any moment); at that width the frame of the moment matches best by far, by its noise.
    """
    h, w = shot.shape[:2]
    region = cv2.cvtColor(shot[h // 3 :, : int(0.45 * w)], cv2.COLOR_BGR2GRAY).astype(np.float32)
    imgs = [cv2.imdecode(np.frombuffer(j, np.uint8), cv2.IMREAD_GRAYSCALE).astype(np.float32) for _, j, _ in frames]

    def score(img: np.ndarray, width: int) -> float:
        tpl = cv2.resize(img, (width, int(round(img.shape[0] * width / img.shape[1]))), interpolation=cv2.INTER_AREA)
        if tpl.shape[0] > region.shape[0] or tpl.shape[1] > region.shape[1]:
            return -2.0
        return float(cv2.matchTemplate(region, tpl, cv2.TM_CCOEFF_NORMED).max())

    widths = range(160, imgs[0].shape[1] + 1, 2)
    width = max(widths, key=lambda wd: score(imgs[0], wd))
    return int(np.argmax([score(img, width) for img in imgs]))


@pytest.fixture(scope="module")
def blank_page(tmp_path_factory, worlds) -> np.ndarray:
    from autonav.viz.meshcat_twin import TwinView

    d = tmp_path_factory.mktemp("blank")
    with TwinView(worlds["straight-v1"]) as view:
        view.vis.delete()  # meshcat's background only
        (d / "blank.html").write_text(view.static_html())
    return _screenshot((d / "blank.html").as_uri(), d / "blank.png", d / "profile")


@pytest.mark.skipif(
    CHROMIUM is None and os.environ.get("AUTONAV_REQUIRE_BROWSER") != "1", reason="chromium not installed"
)
@pytest.mark.parametrize("wid", list(GOALS))
def test_replay_at_three_times_shows_that_moment(worlds, wid, tmp_path, blank_page):
    """The recorded replay at 1, 2.5 and 4 s: phantom framed, robot where the truth was, route, and the X-ray of that time."""
    from autonav.viz.meshcat_twin import TwinSink
    from autonav.viz.replay import replay_frames

    w = worlds[wid]
    record = tmp_path / "replay.html"
    truths = _Truths()
    sink = TwinSink(w, record=str(record))
    try:
        run_episode(w, RunSettings(goal=GOALS[wid], seed=0, max_time_s=4.3), sinks=[sink, truths])
    finally:
        sink.view.close()
    assert sink.replay_camera is not None
    offset_m, height_m = sink.replay_camera
    html = record.read_text()
    frames = replay_frames(html)
    assert len(frames) >= 10 and all(f[1] is not None for f in frames), "the replay kept no X-ray frames"
    times = np.array([f[0] for f in frames])
    assert np.all(np.diff(times) >= 0.25 - 1e-6)
    shots = {}
    for t in (1.0, 2.5, 4.0):
        # Headless Chromium on a loaded machine now and then shoots before the replay has drawn the
        # moment's robot (seen in CI: the phantom drawn, no marker; and seen in a fresh clone: the
        # marker still where the robot was at an earlier moment, 28 px off): another shot, checked
        # as strictly.
        for attempt in range(3):
            shot = _screenshot(
                f"{record.as_uri()}#t={t}", tmp_path / f"t{t}-{attempt}.png", tmp_path / f"profile-{t}-{attempt}"
            )
            shots[t] = shot
            drawn = _drawn(shot, blank_page)
            h, wpx = drawn.shape
            right = drawn[40:, int(0.45 * wpx) :]  # the 3-D view beside the X-ray panel
            ys, xs = np.nonzero(right)
            span = max(np.ptp(xs) / right.shape[1], np.ptp(ys) / right.shape[0])
            assert right.mean() > 0.02 and span > 0.6, (
                f"{wid} t={t}: the phantom covers {right.mean():.1%}, spans {span:.0%}"
            )
            # The robot's ring (yellow) is where the truth was at that moment.
            t_truth, p = min(truths.at, key=lambda a: abs(a[0] - t))
            assert abs(t_truth - t) < 0.1
            u, v = _project(p, offset_m, height_m, shot.shape)
            lo, hi = w.lumen.mesh.bounds
            ring_mm = 1.3 * max(2.0 * w.robot.radius_mm, 0.015 * float(np.max(hi - lo)))
            r = int(np.ceil(abs(_project(p + [ring_mm, 0, 0], offset_m, height_m, shot.shape)[0] - u))) + 6
            win = shot[max(0, int(v) - r) : int(v) + r, max(0, int(u) - r) : int(u) + r].astype(int)
            b, g, rr = win[..., 0], win[..., 1], win[..., 2]
            # Yellow, also as seen through the see-through lumen of a 3-D phantom (about 160, 170, 100).
            yellow = (rr > 130) & (g > 130) & (b < np.minimum(rr, g) - 40) & (g > 0.8 * rr)
            if yellow.sum() >= 6:
                ys, xs = np.nonzero(yellow)  # the ring's box: its centre stands when a label covers part of it
                cx = 0.5 * (xs.min() + xs.max()) + max(0, int(u) - r)
                cy = 0.5 * (ys.min() + ys.max()) + max(0, int(v) - r)
                if np.hypot(cx - u, cy - v) < 8:
                    break
        assert yellow.sum() >= 6, f"{wid} t={t}: no robot marker near ({u:.0f}, {v:.0f}) px"
        assert np.hypot(cx - u, cy - v) < 8, f"{wid} t={t}: marker at ({cx:.0f}, {cy:.0f}), truth at ({u:.0f}, {v:.0f})"
        # The route (magenta, seen through the lumen).
        s = shot[40:, int(0.45 * wpx) :].astype(int)
        magenta = (s[..., 2] > 110) & (s[..., 0] > 150) & (s[..., 1] < 110) & (s[..., 2] > s[..., 1] + 60)
        assert magenta.sum() > 40, f"{wid} t={t}: no route drawn"
        # The X-ray panel shows the frame of that moment (the last kept at or before t).
        expect = int(np.searchsorted(times, t + 1e-6) - 1)
        got = _best_panel_match(shot, frames)
        assert got == expect, (
            f"{wid} t={t}: the panel shows the frame of {times[got]:.2f} s, expected {times[expect]:.2f} s"
        )


@pytest.mark.skipif(
    CHROMIUM is None and os.environ.get("AUTONAV_REQUIRE_BROWSER") != "1", reason="chromium not installed"
)
def test_follow_view_keeps_the_small_robot_centred_and_large(worlds, tmp_path):
    """``--follow``: the 1.5 mm helix at the centre of a close view, its ring many pixels wide."""
    from autonav.viz.meshcat_twin import TwinSink

    w = worlds["branch-v1"]
    record = tmp_path / "follow.html"
    sink = TwinSink(w, record=str(record), follow=True)
    try:
        run_episode(w, RunSettings(goal="END_B2", seed=0, max_time_s=3.2), sinks=[sink])
    finally:
        sink.view.close()
    shot = _screenshot(f"{record.as_uri()}#t=3.0", tmp_path / "f.png", tmp_path / "profile")
    h, wpx = shot.shape[:2]
    s = shot.astype(int)
    b, g, r = s[..., 0], s[..., 1], s[..., 2]
    yellow = (r > 130) & (g > 130) & (b < np.minimum(r, g) - 40) & (g > 0.8 * r)
    yellow[:40] = False
    yellow[:, : int(0.45 * wpx)] = False  # the X-ray panel (its detection box is yellow too)
    ys, xs = np.nonzero(yellow)
    assert len(xs) > 50
    cx, cy = 0.5 * (xs.min() + xs.max()), 0.5 * (ys.min() + ys.max())
    assert abs(cx - wpx / 2) < 15 and abs(cy - h / 2) < 15, f"ring at ({cx:.0f}, {cy:.0f})"
    assert xs.max() - xs.min() > 25  # the ring (4 % of a 22.5 mm window) is large on screen
