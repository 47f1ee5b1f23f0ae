"""Arm limits, command validation and command sinks."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from autonav.control.arm import ArmLimits, ArmState, JsonLinesSink, ZmqSink, arm_step, command_clips, validate_command
from autonav.errors import CommandLimitError
from autonav.messages import MagnetCommand


@pytest.fixture(scope="module")
def limits(worlds):
    return ArmLimits.from_world(worlds["maze-v1"])


def ok_cmd(limits, **kw):
    c = 0.5 * (limits.keepout_lo_mm + limits.keepout_hi_mm)
    base = dict(position_mm=c + [0, 0, 150.0], axis=np.array([0, 0, 1.0]), frequency_hz=10.0)
    base.update(kw)
    return MagnetCommand(**base)


def test_valid_command_passes(limits):
    cmd = ok_cmd(limits)
    assert validate_command(cmd, limits) is cmd


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(frequency_hz=150.0), r"\|frequency\| 150.00 Hz > 100 Hz"),
        (dict(axis=np.array([0, 0, 2.0])), "axis is not a unit vector"),
        (dict(frequency_hz=float("nan")), "non-finite"),
    ],
)
def test_invalid_commands_are_refused(limits, kw, match):
    with pytest.raises(CommandLimitError, match=match):
        validate_command(ok_cmd(limits, **kw), limits)


def test_workspace_violations_are_refused(limits):
    c = 0.5 * (limits.keepout_lo_mm + limits.keepout_hi_mm)
    with pytest.raises(CommandLimitError, match="from the phantom"):
        validate_command(ok_cmd(limits, position_mm=c + [0, 0, 10.0]), limits)
    with pytest.raises(CommandLimitError, match="beyond the arm's reach"):
        validate_command(ok_cmd(limits, position_mm=limits.base_mm + [0, 0, 900.0]), limits)


def test_projection_keeps_distance_and_reach(limits):
    rng = np.random.default_rng(3)
    c = 0.5 * (limits.keepout_lo_mm + limits.keepout_hi_mm)
    for _ in range(200):
        p = c + rng.normal(0, 300, 3)
        q = limits.project_workspace(p)
        assert limits.keepout_distance(q) >= limits.min_distance_mm - 1e-6
        assert np.linalg.norm(q - limits.base_mm) <= limits.reach_mm + 1e-6
        if (
            limits.keepout_distance(p) >= limits.min_distance_mm
            and np.linalg.norm(p - limits.base_mm) <= limits.reach_mm
        ):
            assert np.allclose(p, q)


def test_arm_step_clips_speed_axis_rate_and_frequency(limits):
    c = 0.5 * (limits.keepout_lo_mm + limits.keepout_hi_mm)
    s = ArmState(c + [0, 0, 150.0], np.array([0, 0, 1.0]), 0.0, 0.0)
    cmd = MagnetCommand(c + [200.0, 0, 150.0], np.array([1.0, 0, 0]), 500.0)
    dt = 0.01
    clips = command_clips(s, cmd, limits, 1.0 / 15.0, 0.0)
    s2 = arm_step(s, cmd, limits, dt)
    kinds = {c_.what for c_ in clips}
    assert {"speed_mm_s", "axis_rate_rad_s", "frequency_hz"} <= kinds
    assert np.linalg.norm(s2.position_mm - s.position_mm) == pytest.approx(limits.max_speed_mm_s * dt)
    ang = np.arccos(np.clip(s2.axis @ s.axis, -1, 1))
    assert ang == pytest.approx(limits.max_axis_rate_rad_s * dt)
    assert abs(s2.frequency_hz) <= limits.max_frequency_hz


def test_arm_converges_with_first_order_lag(limits):
    c = 0.5 * (limits.keepout_lo_mm + limits.keepout_hi_mm)
    s = ArmState(c + [0, 0, 150.0], np.array([0, 0, 1.0]), 0.0, 0.0)
    cmd = MagnetCommand(c + [1.0, 0, 150.0], np.array([0, 0, 1.0]), 10.0)
    assert not command_clips(s, cmd, limits, 1.0 / 15.0, 0.0)
    s1 = arm_step(s, cmd, limits, limits.lag_s)
    assert s1.position_mm[0] - s.position_mm[0] == pytest.approx(1 - np.exp(-1), rel=1e-9)


def test_json_lines_sink_writes_valid_and_refuses_invalid(limits):
    buf = io.StringIO()
    sink = JsonLinesSink(limits, stream=buf)
    sink.send(ok_cmd(limits, timestamp_s=1.5))
    with pytest.raises(CommandLimitError):
        sink.send(ok_cmd(limits, frequency_hz=1000.0))
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1
    row = json.loads(lines[0])
    assert row["frequency_hz"] == 10.0 and row["timestamp_s"] == 1.5 and len(row["position_mm"]) == 3


def test_zmq_sink_publishes_on_loopback(limits):
    import zmq

    sink = ZmqSink(limits, port=0 + 55991)
    sub = zmq.Context.instance().socket(zmq.SUB)
    sub.connect(sink.endpoint)
    sub.setsockopt(zmq.SUBSCRIBE, b"magnet")
    got = None
    poller = zmq.Poller()
    poller.register(sub, zmq.POLLIN)
    for _ in range(50):  # PUB/SUB joins late: resend until the subscriber hears one (bounded)
        sink.send(ok_cmd(limits))
        if poller.poll(50):
            got = sub.recv_multipart()
            break
    sub.close(linger=0)
    sink.close()
    assert got is not None and got[0] == b"magnet"
    assert json.loads(got[1])["frequency_hz"] == 10.0
