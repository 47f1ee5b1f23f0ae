"""Operator inputs: simulated operators, the Python API, ZeroMQ JSON lines, the operator page's API."""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from types import SimpleNamespace

import numpy as np
import pytest

from autonav.assist.arbiter import AssistArbiter, AssistSettings
from autonav.assist.field import build_assist_map
from autonav.assist.operators import ApiOperator, SimOperator, SimOperatorSettings, ZmqOperator, parse_command
from autonav.assist.run import world_map
from autonav.assist.web import WebOperator
from autonav.episode.assets import WorldAssets
from autonav.errors import SettingsError
from autonav.worldgen.tube import TubeParams, generate_tube
from tests.assist.conftest import assert_b1_too_narrow, goals_of

DT = 1.0 / 15.0


@pytest.fixture(scope="module")
def anatomy(branch):
    return build_assist_map(
        WorldAssets.of(branch).centerline, goals_of(branch), branch.robot.radius_mm, gate_narrow=False
    )


def _record(t, p):
    est = SimpleNamespace(position_mm=np.asarray(p, float), valid=True)
    return SimpleNamespace(step=SimpleNamespace(time_s=t, estimate=est))


def _commands(op, p, n=40):
    out = []
    for i in range(n):
        t = i * DT
        op.frame(_record(t, p))
        out.append(op.poll(t).velocity_mm_s)
    return np.array(out)


def test_sim_operator_heads_for_its_goal_with_lag_and_is_reproducible(anatomy):
    s = SimOperatorSettings(goal="END_B3", noise=0.0, lag_s=0.2, lapse_per_s=0.0)
    u = _commands(SimOperator(s, anatomy, seed=1), [30.0, 0.0, 0.0])
    assert not np.any(u[:3])  # nothing seen 0.2 s ago yet
    assert np.allclose(u[10], [6.0, 0.0, 0.0], atol=1e-3)
    noisy = SimOperatorSettings(goal="END_B3", noise=0.6)
    a = _commands(SimOperator(noisy, anatomy, seed=7), [30.0, 0.0, 0.0])
    b = _commands(SimOperator(noisy, anatomy, seed=7), [30.0, 0.0, 0.0])
    c = _commands(SimOperator(noisy, anatomy, seed=8), [30.0, 0.0, 0.0])
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    sd = np.std(a[10:, 1])
    assert 0.5 * 3.6 < sd < 1.5 * 3.6  # noise 0.6 of its 6 mm/s command


def test_pusher_pushes_sideways_and_hands_off_only_holds_the_deadman(anatomy):
    push = SimOperator(SimOperatorSettings(goal="END_B3", kind="pusher", noise=0.0, lapse_per_s=0.0), anatomy, 0)
    u = _commands(push, [30.0, 0.5, 0.0])
    assert u[-1][1] > 3.0  # toward the nearer (+y) wall
    idle = SimOperator(SimOperatorSettings(goal="END_B3", kind="hands-off"), anatomy, 0)
    cmd = idle.poll(0.0)
    assert cmd.deadman and not np.any(cmd.velocity_mm_s)
    with pytest.raises(SettingsError, match="operator goal 'NOPE'"):
        SimOperator(SimOperatorSettings(goal="NOPE"), anatomy, 0)
    with pytest.raises(SettingsError, match="unknown operator kind"):
        SimOperatorSettings(goal="END_B3", kind="sleepy")


def test_parse_command_names_what_is_wrong():
    v, dead = parse_command('{"velocity_mm_s": [1, 2, 3], "deadman": false}')
    assert np.array_equal(v, [1, 2, 3]) and dead is False
    for line, msg in [
        ("not json", "not JSON"),
        ('{"v": 1}', '"velocity_mm_s"'),
        ('{"velocity_mm_s": [1, 2]}', "3 numbers"),
        ('{"velocity_mm_s": [1, 2, true]}', "3 numbers"),
        ('{"velocity_mm_s": [1, 2, 3], "deadman": 1}', '"deadman"'),
    ]:
        with pytest.raises(SettingsError, match=msg):
            parse_command(line)


def test_api_operator_times_out_to_a_released_deadman():
    api = ApiOperator(timeout_s=0.5)
    assert api.poll(0.0) is None
    api.send([1.0, 0.0, 0.0])
    assert api.poll(0.1).deadman
    stale = api.poll(0.7)
    assert not stale.deadman and not np.any(stale.velocity_mm_s)


def test_zmq_operator_on_loopback_takes_json_lines_and_counts_bad_ones(branch_map):
    zmq = pytest.importorskip("zmq")
    op = ZmqOperator()
    try:
        assert op.url.startswith("tcp://127.0.0.1:")
        push = zmq.Context.instance().socket(zmq.PUSH)
        push.setsockopt(zmq.LINGER, 0)
        push.connect(op.url)
        push.send(b'{"velocity_mm_s": [0, 1, 0]')  # truncated
        push.send(json.dumps({"velocity_mm_s": [0.0, 2.5, 0.0], "deadman": True}).encode())
        cmd = None
        t_end = time.monotonic() + 10.0
        while cmd is None and time.monotonic() < t_end:
            cmd = op.poll(0.0)
            time.sleep(0.01)  # the messages cross the loopback asynchronously
        assert cmd is not None and np.allclose(cmd.velocity_mm_s, [0.0, 2.5, 0.0])
        assert op.rejected == 1 and "not JSON" in op.last_error
        # Requests to the arbiter on the same socket: applied at its next frame, bad ones counted.
        arb = AssistArbiter(branch_map, AssistSettings(), 0.75)
        op.attach(arb)
        push.send(json.dumps({"mode": "teleop", "speed_limit_mm_s": 3.0}).encode())
        push.send(json.dumps({"mode": "fly"}).encode())
        t_end = time.monotonic() + 10.0
        while op.rejected < 2 and time.monotonic() < t_end:
            op.poll(0.0)
            time.sleep(0.01)
        assert op.rejected == 2 and "unknown assist mode 'fly'" in op.last_error
        assert arb._pending == {"mode": "teleop", "speed_limit_mm_s": 3.0}
        push.close()
    finally:
        op.close()


def _post(url, obj):
    req = urllib.request.Request(url, data=json.dumps(obj).encode(), headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def test_operator_page_serves_controls_state_and_commands_on_loopback(branch_map):
    page = WebOperator(timeout_s=0.3)
    try:
        assert page.url.startswith("http://127.0.0.1:")
        html = urllib.request.urlopen(page.url, timeout=5).read().decode()
        for control in ('id="dead"', 'data-mode="assist"', 'id="goal"', 'id="speed"', "getGamepads", 'id="post"'):
            assert control in html
        assert _post(page.url + "mode", {"mode": "teleop"}) == (400, {"error": "the run has not started yet"})
        arb = AssistArbiter(branch_map, AssistSettings(), 0.75)
        page.attach(arb)
        assert _post(page.url + "input", {"velocity_mm_s": [1.0, 0.0, 0.0], "deadman": True})[0] == 200
        assert np.allclose(page.poll(0.0).velocity_mm_s, [1.0, 0.0, 0.0])
        code, body = _post(page.url + "input", {"velocity_mm_s": [1.0, "x", 0.0]})
        assert code == 400 and "3 numbers" in body["error"]
        assert _post(page.url + "mode", {"mode": "fly"})[0] == 400
        assert _post(page.url + "mode", {"mode": "auto"})[0] == 200
        assert _post(page.url + "goal", {"goal": "END_B3"})[0] == 200
        assert _post(page.url + "speed", {"speed_limit_mm_s": 4.0})[0] == 200
        state = json.loads(urllib.request.urlopen(page.url + "state", timeout=5).read())
        assert state["mode"] == "assist"  # applied at the next frame, not by the request
        assert state["candidates"] == ["END_B2", "END_B3", state["candidates"][2]]
        assert len(state["closed"]) == 1 and state["closed"][0].startswith("END_B1 (")
        assert_b1_too_narrow(state["closed"][0][len("END_B1 (") : -1])
        assert _post(page.url + "input", {"velocity_mm_s": [0.0, 0.0, 0.0], "deadman": False})[0] == 200
        assert not page.poll(0.05).deadman  # released: the next frame holds
    finally:
        page.close()


def test_a_wrong_turn_is_never_the_place_the_robot_already_is(anatomy, tmp_path):
    names = [c.name for c in anatomy.candidates]
    at_b2 = anatomy.candidates[names.index("END_B2")].position_mm
    s = SimOperatorSettings(goal="END_B3", kind="wrong-branch", noise=0.0, lag_s=0.0, lapse_per_s=0.0)
    op = SimOperator(s, anatomy, 0)
    assert names[op.wrong_k] == "END_B2"  # the end nearest its goal
    _commands(op, at_b2, n=2)
    assert op.wrong_k is not None and names[op.wrong_k] not in ("END_B2", "END_B3")
    # A tube has only its two ends: the operator starts at one, so it has no wrong turn to take
    # and heads for its goal (it used to push into the start's end wall for the whole run).
    tube = generate_tube(TubeParams(bends=1, three_d=False, length_mm=60.0, radius_mm=2.0), 11).world(tmp_path / "t")
    tmap = world_map(tube, gate_narrow=False)
    op = SimOperator(SimOperatorSettings(goal="END", kind="wrong-branch", noise=0.0, lag_s=0.0), tmap, 0)
    u = _commands(op, tube.start.position_mm, n=2)
    assert op.wrong_k is None
    to_goal = tmap.direction([c.name for c in tmap.candidates].index("END"), np.asarray(tube.start.position_mm), 6.0)
    assert float(u[-1] @ to_goal) > 5.0
