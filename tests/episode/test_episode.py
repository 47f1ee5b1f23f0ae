"""The episode: builder with injected parts, the loop with a clock and an operator, the result's JSON."""

from __future__ import annotations

import time

import numpy as np
import pytest

from autonav.control.arm import ArmLimits
from autonav.control.robots import params_from_spec
from autonav.control.settings import ControlSettings
from autonav.control.stack import make_control
from autonav.episode.assets import WorldAssets
from autonav.episode.builder import build_episode
from autonav.episode.loop import RealTimeClock, run_loop
from autonav.episode.spec import EpisodeSpec, PerceptionSpec
from autonav.messages import DesiredMotion, OperatorInput

SUMMARY_KEYS = {
    "world", "goal", "controller", "perception", "seed", "success", "reason", "time_to_goal_s",
    "path_length_mm", "route_length_mm", "lateral_error_rms_mm", "lateral_error_max_mm",
    "lateral_error_3d_rms_mm", "wall_contact_s", "wall_penetrations", "clipped_commands", "moves",
    "route_moves", "replans", "solver_failures", "latency_ms", "safety_events", "frames",
    "twin_error_rms_mm", "dose", "final_position_mm", "final_distance_to_goal_mm", "episode_id",
}  # fmt: skip


class Stop:
    """An arbiter that stops the robot whenever the operator's deadman is released."""

    name = "stop"

    def __init__(self) -> None:
        self.seen: list[OperatorInput | None] = []

    def __call__(self, motion, est, operator, t_s):
        self.seen.append(operator)
        if operator is not None and not operator.deadman:
            return DesiredMotion.hold(t_s, "deadman released")
        return motion


class Operator:
    def poll(self, t_s):
        return OperatorInput(t_s, np.zeros(3), deadman=t_s < 0.5)


def test_injected_stack_clock_and_operator(worlds):
    w = worlds["branch-v1"]
    spec = EpisodeSpec("branch-v1", seed=1, goal="END_B2", max_time_s=1.0, perception=PerceptionSpec("truth"))
    cs = ControlSettings(period_s=1.0 / w.imaging.pulse_rate_pps)
    arb = Stop()
    stack = make_control(
        "mpc", params_from_spec(w.robot), ArmLimits.from_world(w), w.magnet.moment_A_m2, cs, arbiter=arb
    )
    ep = build_episode(spec, world=w, control=stack)
    assert ep.navigator.control is stack and ep.assets is WorldAssets.of(w)
    t0 = time.monotonic()
    res, log = run_loop(ep, clock=RealTimeClock(speed=4.0), operator=Operator())
    # 1 s simulated at 4x real time takes about 0.25 s of wall time, not the few ms of a simulated clock.
    assert time.monotonic() - t0 >= 0.2
    assert len(arb.seen) == res.frames and all(o is not None for o in arb.seen)
    f = np.asarray(log.frequency_hz)
    t = np.asarray(log.t_s) - cs.period_s
    assert np.all(f[t >= 0.5] == 0.0) and np.any(f[t < 0.5] != 0.0)  # released: the magnet stops
    js = res.to_json()
    assert SUMMARY_KEYS <= set(js) and js["episode_id"] == spec.id and js["_total_ms"]


def test_a_refused_run_has_every_key(worlds):
    ep = build_episode(EpisodeSpec("branch-v1", goal="END_B1"), world=worlds["branch-v1"])
    res, log = run_loop(ep)
    js = res.to_json(raw=False)
    assert SUMMARY_KEYS <= set(js) and js["success"] is False and js["reason"].startswith("no feasible route")
    assert js["replans"] == 0 and js["frames"] == 0 and len(js["final_position_mm"]) == 3


def test_world_assets_are_built_once_per_world(worlds):
    w = worlds["maze-v1"]
    a = WorldAssets.of(w)
    assert WorldAssets.of(w) is a and a.centerline.geometry is w.geometry
    assert a.contact_model((0.0, 0.0, -150.0)) is a.contact_model((0.0, 0.0, -150.0))


class Recorder:
    """A sink that keeps every frame record."""

    def __init__(self):
        self.records = []

    def start(self, world, route, calibration):
        pass

    def frame(self, rec):
        self.records.append(rec)

    def close(self, summary):
        pass


class Broken(Recorder):
    def frame(self, rec):
        raise OSError("disk full")


def test_sinks_get_the_truth_the_frame_showed_and_a_failing_sink_is_dropped(worlds):
    w = worlds["branch-v1"]
    spec = EpisodeSpec("branch-v1", seed=1, goal="END_B2", max_time_s=1.0, perception=PerceptionSpec("truth"))
    ep = build_episode(spec, world=w)
    rec, broken = Recorder(), Broken()
    res, log = run_loop(ep, sinks=[broken, rec])
    assert len(rec.records) == res.frames > 10
    period = ep.period_s
    for r in rec.records:
        assert r.frame_truth.time_s == pytest.approx(r.step.time_s)  # the state the frame showed
        assert r.truth.time_s == pytest.approx(r.step.time_s + period)  # the state after the step
    # The run went on without the broken sink, which is named in the result.
    assert res.sink_errors and "Broken stopped: disk full" in res.sink_errors[0]
    assert res.to_json()["sink_errors"] == res.sink_errors
