"""Closed-loop runs with simulated X-ray perception (the product's main job)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from autonav.errors import SettingsError
from autonav.runner import RunSettings, run_episode
from autonav.sim.faults import FaultSettings


def test_maze_with_xray_perception_reaches_the_goal(worlds):
    s, log = run_episode(worlds["maze-v1"], RunSettings(seed=2))
    assert s["perception"] == "xray" and s["detector"] == "learned"
    assert s["success"], s["reason"]
    assert s["wall_penetrations"] == 0 and s["clipped_commands"] == 0
    assert s["twin_error_rms_mm"] < 0.3
    assert s["frames"] == len(log.t_s) and s["dose"]["pulses"] == s["frames"]
    assert set(s["latency_ms"]) == {"perception", "estimation", "planning", "control", "total"}
    assert s["calibration"]["kind"] == "similarity" and s["calibration"]["tre_mm"] < 0.2


def test_hidden_robot_stops_the_magnet_within_one_frame(worlds):
    """The robot is invisible for 2 s: the supervisor holds within one frame of the timeout."""
    w = worlds["branch-v1"]
    rs = RunSettings(
        goal="END_B2", seed=1, max_time_s=7.0, lost_timeout_s=0.5, faults=FaultSettings(hide_s=2.0, hide_at_s=2.0)
    )
    s, log = run_episode(w, rs)
    period = 1.0 / w.imaging.pulse_rate_pps
    t = np.asarray(log.t_s) - period  # log times are after the step: the frame was taken one period earlier
    hold = np.array([h is not None and "lost" in h for h in log.safety_hold])
    first = int(np.argmax(hold))
    assert hold.any() and t[first] >= 2.0
    seen_before = t[(t < 2.0)][-1]  # the last frame that showed the robot
    assert 0.5 < t[first] - seen_before <= 0.5 + period + 1e-9
    freq = np.asarray(log.frequency_hz)
    hidden_and_held = hold & (t < 4.0)
    assert np.all(freq[hidden_and_held] == 0.0)
    # After the robot reappears the run resumes.
    assert any("resume" in e for e in s["safety_events"])
    assert not hold[t > 4.5].any()
    # The summary's own check of the same thing, on the log.
    assert s["lost_stops"] == 1 and s["lost_stops_missed"] == 0
    assert 0.0 <= s["lost_stop_delay_max_s"] <= s["frame_period_s"] + 1e-9
    assert s["commands_beyond_limits"] == 0


def test_truth_and_xray_runs_repeat_exactly_with_one_seed(worlds):
    w = worlds["branch-v1"]
    rs = RunSettings(goal="END_B2", seed=4, max_time_s=3.0, faults=FaultSettings(drop=0.2))
    a, la = run_episode(w, rs)
    b, lb = run_episode(w, rs)
    assert np.array_equal(np.array(la.truth_mm), np.array(lb.truth_mm))
    assert a["frames"] == b["frames"] and a["twin_error_rms_mm"] == b["twin_error_rms_mm"]


def test_bad_run_settings_are_refused():
    with pytest.raises(SettingsError, match="perception"):
        RunSettings(perception="sonar")
    with pytest.raises(SettingsError, match="mode"):
        RunSettings(mode="fluoro")


def test_cli_run_json_contract(tmp_path):
    rec = tmp_path / "run.html"
    vid = tmp_path / "run.mp4"
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "autonav",
            "run",
            "branch-v1",
            "--goal",
            "END_B2",
            "--seed",
            "3",
            "--max-time",
            "2",
            "--record",
            str(rec),
            "--follow",
            "--video",
            str(vid),
            "--faults",
            "drop=0.1",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode in (0, 4), out.stderr
    s = json.loads(out.stdout)
    for key in ("success", "reason", "latency_ms", "twin_error_rms_mm", "frames", "dose", "safety_events", "faults"):
        assert key in s
    assert s["latency_ms"]["total"]["p50"] > 0
    html = rec.read_text()
    assert "<html" in html.lower() and len(html) > 10_000
    from autonav.viz.replay import replay_frames

    kept = replay_frames(html)  # the replay's X-ray panel: a frame every 0.25 s or more of the 2 s run
    assert 4 <= len(kept) <= 9 and kept[0][0] < 0.2 and kept[-1][0] <= 2.0
    assert all(j is not None and "mm from the robot" in text for _t, j, text in kept)
    assert vid.stat().st_size > 1000
    import cv2

    from autonav.viz.video import BAND_PX
    from autonav.world import resolve_world

    cap = cv2.VideoCapture(str(vid))
    ok, first = cap.read()
    cap.release()
    w_px, h_px = resolve_world("branch-v1").imaging.image_size_px
    assert ok and first.shape[:2] == (h_px + BAND_PX, w_px)
    assert first[: BAND_PX // 4].mean() < 60  # text sits on the dark band above the image, not on it
    bad = subprocess.run(
        [sys.executable, "-m", "autonav", "run", "branch-v1", "--faults", "dorp=1"], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "unknown fault 'dorp'" in bad.stderr and "Traceback" not in bad.stderr


def test_ctrl_c_stops_the_magnet_then_saves_the_recording(tmp_path):
    import signal

    rec = tmp_path / "run.html"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "autonav",
            "run",
            "straight-v1",
            "--goal",
            "END,LEFT",
            "--record",
            str(rec),
            "--json",
            "--progress",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # A shell's background job ignores SIGINT, and children inherit that: restore the default.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    assert p.stderr is not None
    seen = ""
    while "simulated" not in seen:  # the progress bar: the loop is running
        ch = p.stderr.read(1)
        assert ch, "the run ended before it showed progress"
        seen += ch
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, seen + err
    s = json.loads(out)
    assert s["reason"] == "interrupted" and s["safety_events"][-1].endswith("stop: interrupted (Ctrl-C)")
    assert s["frames"] < 600  # it did not run to the end
    assert rec.is_file() and "<html" in rec.read_text().lower()


def test_summary_has_schema_version_settings_contact_split_and_files(tmp_path):
    import contextlib
    import io

    from autonav import __version__
    from autonav.cli import main

    rec = tmp_path / "run.html"
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        code = main(["run", "maze-v1", "--perception", "truth", "--max-time", "3", "--record", str(rec), "--json"])
    assert code == 4  # 3 s is too short for the maze
    s = json.loads(out.getvalue())
    assert s["schema"] == 1 and s["version"] == __version__
    assert s["settings"]["pps"] == 15.0 and s["settings"]["max_time_s"] == 3.0 and s["settings"]["seed"] == 0
    assert s["settings"]["faults"]["drop"] == 0.0
    # The bead rests on the floor: nearly all its contact is floor contact, and the split adds up.
    assert s["floor_contact_s"] + s["side_wall_contact_s"] == pytest.approx(s["wall_contact_s"], abs=1e-3)
    assert s["floor_contact_s"] > 0.8 * s["wall_contact_s"]
    assert s["files"] == [str(rec)] and rec.is_file()


def test_progress_line_by_distance_along_the_route_and_legs():
    from autonav.cli.run import Progress

    line = Progress.line(
        {"t_s": 10.0, "max_time_s": 120.0, "along_mm": 50.0, "route_length_mm": 100.0, "leg": 0, "legs": 1}
    )
    assert " 50 %" in line and "50.0 / 100.0 mm" in line and "about 10 s left" in line
    line = Progress.line(
        {"t_s": 30.0, "max_time_s": 120.0, "along_mm": 50.0, "route_length_mm": 100.0, "leg": 1, "legs": 2}
    )
    assert " 75 %" in line and "leg 2 of 2" in line and "about 10 s left" in line
    assert "no route yet" in Progress.line({"t_s": 1.0, "max_time_s": 120.0, "along_mm": None, "route_length_mm": None})


@pytest.mark.parametrize("goal", ["ILIAC_A", "ILIAC_B"])
def test_aorta_to_both_iliacs_from_one_plane(worlds, goal):
    """The aorta in 3-D from single-plane X-ray: depth from the lumen along the beam, the robot
    climbing the inlet's slope (seed 1 stalled there before the slide compensation)."""
    s, _ = run_episode(worlds["aorta-v1"], RunSettings(goal=goal, seed=1))
    assert s["success"], s["reason"]
    assert s["wall_penetrations"] == 0 and s["commands_beyond_limits"] == 0
    assert s["twin_error_inplane_rms_mm"] <= 0.3
    assert s["twin_error_depth_rms_mm"] <= 1.0
    assert s["branch_assignment_accuracy"] >= 0.99
    # The centerline prior puts a robot on the aorta's floor 5 mm too high.
    c, _ = run_episode(worlds["aorta-v1"], RunSettings(goal=goal, seed=1, depth="centerline", max_time_s=3.0))
    assert c["twin_error_depth_rms_mm"] > 3.0


def test_aorta_biplane_sees_the_robot_fall_to_the_floor(worlds):
    """The robot starts in mid-lumen and sinks about 7 mm in its first 0.3 s. One plane's lumen
    depth puts it on the floor from the first frame (wrong until it lands); a lateral plane
    follows the fall (from the second frame: the helix starts end-on to the lateral beam)."""
    w = worlds["aorta-v1"]
    one, log1 = run_episode(w, RunSettings(goal="ILIAC_A", seed=1, max_time_s=1.5))
    two, log2 = run_episode(w, RunSettings(goal="ILIAC_A", seed=1, max_time_s=1.5, planes=2))
    falling1 = np.asarray(log1.twin_depth_error_mm[1:5])
    falling2 = np.asarray(log2.twin_depth_error_mm[1:5])
    assert falling1.max() > 2.0
    assert falling2.max() < 0.3
    assert two["twin_error_depth_rms_mm"] < one["twin_error_depth_rms_mm"]
    assert two["wall_penetrations"] == 0 and two["commands_beyond_limits"] == 0
    assert two["twin_error_inplane_rms_mm"] <= 0.3
