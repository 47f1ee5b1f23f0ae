"""``autonav assist``: a run with a person (or a simulated one) at the controls."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from typing import Any

from autonav.cli.common import EXIT_GOAL_NOT_REACHED, EXIT_INTERRUPTED, EXIT_OK, SEED, arg_number, check_stop, emit
from autonav.validate import MAX_PULSE_RATE_PPS, MAX_RUN_TIME_S


def cmd_assist(a: argparse.Namespace) -> int:
    made: dict[str, Any] = {"twin": None, "operator": None}
    try:
        return _assist(a, made)
    finally:
        if made["operator"] is not None and a.operator != "sim":
            made["operator"].close()  # the page's or the socket's port is freed
        if made["twin"] is not None:
            made["twin"].view.close()


def _assist(a: argparse.Namespace, made: dict[str, Any]) -> int:
    from autonav.assist.arbiter import AssistSettings
    from autonav.assist.run import AssistRunSettings, check_names, default_goal, run_assist, sim_operator
    from autonav.episode.loop import RealTimeClock
    from autonav.episode.spec import SinksSpec
    from autonav.errors import SettingsError
    from autonav.fileio import check_writable
    from autonav.runner import RunSettings
    from autonav.viz.sinks import make_sinks
    from autonav.world import resolve_world

    w = resolve_world(a.world)
    person = a.operator != "sim"
    max_time = a.max_time if a.max_time is not None else (1800.0 if person else 120.0)
    forbid = tuple(f.strip() for f in a.forbid.split(",") if f.strip()) if a.forbid else ()
    settings = AssistRunSettings(
        mode=a.mode,
        goal=a.goal,
        forbid=forbid,
        run=RunSettings(
            controller=a.controller,
            seed=a.seed,
            max_time_s=max_time,
            pps=a.pps,
            perception=a.perception,
            dose_photons_per_px=a.dose,
        ),
        assist=AssistSettings(
            speed_limit_mm_s=a.speed_limit,
            on_input=a.on_input,
            # A simulated operator in auto lets the policy drive without holding a switch.
            auto_needs_deadman=person,
        ),
    )
    if a.goal:
        w.goal(a.goal)  # named errors before any geometry is built
    check_names(w, forbid, "--forbid")
    if not a.goal:
        a.goal = default_goal(w, forbid)
        settings = replace(settings, goal=a.goal)
    if a.record:
        check_writable(a.record, "--record")
    if a.log_csv:
        check_writable(a.log_csv, "--log-csv")
    if not person and (a.operator_kind is None) and a.mode == "auto":
        a.operator_kind = "hands-off"
    if person and a.operator_kind is not None:
        raise SettingsError("--operator-kind is for --operator sim")
    sinks, twin = make_sinks(SinksSpec(view=a.view, record=a.record, host=a.host, follow=a.follow), w)
    made["twin"] = twin
    if twin is not None and a.view:
        sys.stderr.write(f"autonav assist: live twin on {twin.url}\n")
    clock = None
    if a.operator == "sim":
        operator: Any = sim_operator(w, a.goal, a.operator_kind or "goal", a.operator_noise, a.operator_lag_s, a.seed)
    elif a.operator == "zmq":
        from autonav.assist.operators import ZmqOperator

        operator = ZmqOperator(host=a.host, port=a.port)
        sys.stderr.write(f"autonav assist: send JSON lines to {operator.url} (ZeroMQ PUSH)\n")
        clock = RealTimeClock()
    else:
        from autonav.assist.web import WebOperator

        operator = WebOperator(twin_url=twin.url if twin is not None and a.view else None, host=a.host, port=a.port)
        sys.stderr.write(f"autonav assist: operator page on {operator.url} (hold Space to move)\n")
        clock = RealTimeClock()
    made["operator"] = operator

    def on_frame(info: dict[str, Any]) -> None:
        check_stop()

    summary, _ = run_assist(w, settings, operator, sinks, clock=clock, on_frame=on_frame, log_csv=a.log_csv)
    if hasattr(operator, "finished"):
        operator.finished = {"success": summary["success"], "reason": summary["reason"]}
    summary.pop("_control_ms", None)
    summary.pop("_total_ms", None)
    if a.record and twin is not None and twin.html_path:
        summary["record"] = str(a.record)
    summary["files"] = [summary[k] for k in ("record", "log_csv") if k in summary]
    if a.json:
        emit(summary)
    else:
        _print(summary)
    if summary["reason"] == "interrupted":
        return EXIT_INTERRUPTED
    if a.view:  # as for `autonav run --view`: the twin (and the page's last state) stay up
        from autonav.cli.run import _serve_until_interrupted

        sys.stderr.write("autonav assist: run ended; the twin and the page stay up (Ctrl-C to quit)\n")
        _serve_until_interrupted(twin)
    return EXIT_OK if summary["success"] else EXIT_GOAL_NOT_REACHED


def _print(s: dict[str, Any]) -> None:
    def f(v: Any, unit: str = "", fmt: str = ".2f") -> str:
        return "-" if v is None else f"{v:{fmt}}{unit}"

    print(
        f"{s['world']} -> {s['goal_intended']} ({s['mode']}, seed {s['seed']}): "
        f"{'SUCCESS' if s['success'] else 'FAILED'} - {s['reason']}"
    )
    print(
        f"  time to goal {f(s['time_to_goal_s'], ' s', '.1f')}, lateral error rms {f(s.get('lateral_error_rms_mm'), ' mm', '.3f')}"
        f" (route to the intended goal), side-wall contact {s['side_wall_contact_s']:.1f} s, "
        f"penetrations {s['wall_penetrations']}"
    )
    print(
        f"  goal inferred {s['goal_inferred'] or '-'} since {f(s['goal_inferred_at_s'], ' s', '.1f')}"
        f" (last junction at {f(s['last_junction_at_s'], ' s', '.1f')}); assist authority {f(s['authority_share'], '', '.2f')}"
    )
    print(
        f"  operator effort {f(s['operator_effort_mm'], ' mm', '.1f')}; fixture interventions {s['interventions']}; "
        f"forbidden entries {s['forbidden_entries']}"
        + (f" (closed: {', '.join(s['forbidden'])})" if s["forbidden"] else "")
    )
    for f in s["files"]:
        print(f"  wrote {f}")
    sys.stdout.flush()


def register(sub: Any) -> None:
    p = sub.add_parser(
        "assist",
        help="a person (page, ZeroMQ) or a simulated operator at the controls, with shared-autonomy assist; "
        "exit 0 success, 4 goal not reached",
    )
    p.add_argument("world")
    p.add_argument("--mode", choices=["teleop", "assist", "auto"], default="assist")
    p.add_argument(
        "--operator",
        choices=["web", "zmq", "sim"],
        default="web",
        help="web: the operator page (keyboard, gamepad); zmq: JSON lines over ZeroMQ; sim: a simulated operator",
    )
    p.add_argument(
        "--goal",
        default=None,
        help="the goal the run ends at (default: the world's first the robot can reach); with --operator sim the operator's "
        "intention, which the assist is not told; in auto the goal picked",
    )
    p.add_argument("--forbid", default=None, help="goals or branch ends (end N) closed to the robot: NAME[,NAME]")
    p.add_argument(
        "--operator-noise",
        type=arg_number(0, 10, unit=""),
        default=0.6,
        help="simulated operator: noise as a share of its command",
    )
    p.add_argument(
        "--operator-lag-s",
        type=arg_number(0, 10, unit="s"),
        default=0.2,
        help="simulated operator: display and reaction lag, s",
    )
    p.add_argument(
        "--operator-kind",
        choices=["goal", "wrong-branch", "pusher", "hands-off"],
        default=None,
        help="simulated operator: goal-directed (default; hands-off in auto), a wrong branch then a "
        "correction, one that pushes into walls and closed branches",
    )
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument("--speed-limit", type=arg_number(0, 100, lo_open=True, unit="mm/s"), default=8.0, help="mm/s")
    p.add_argument(
        "--on-input", choices=["takeover", "pause"], default="takeover", help="auto: what operator input does"
    )
    p.add_argument("--controller", choices=["mpc", "nmpc", "pursuit"], default="mpc")
    p.add_argument("--perception", choices=["xray", "truth"], default="xray")
    p.add_argument("--dose", type=arg_number(0, 1e7, lo_open=True, unit="photons/px"), default=2000.0)
    p.add_argument("--pps", type=arg_number(0.5, MAX_PULSE_RATE_PPS, unit="pps"), default=None)
    p.add_argument(
        "--max-time",
        type=arg_number(0, MAX_RUN_TIME_S, lo_open=True, unit="s"),
        default=None,
        help="s before giving up (default 120 simulated, 1800 with a person)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address the page, ZeroMQ and twin bind (default: this machine)")
    p.add_argument("--port", type=int, default=0, help="port of the page or the ZeroMQ socket (0: a free one)")
    p.add_argument("--view", action="store_true", help="the live twin (beside the controls on the operator page)")
    p.add_argument("--record", default=None, help="write an HTML replay of the run")
    p.add_argument(
        "--log-csv",
        default=None,
        help="write every frame's operator input, command, estimate, truth, inferred goal and authority as CSV",
    )
    p.add_argument("--follow", action="store_true", help="the twin follows the robot")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_assist)
