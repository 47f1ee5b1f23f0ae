"""``autonav bench``: list, generate, run, report and compare benchmark suites."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from autonav.bench import EXECUTORS
from autonav.cli.common import EXIT_INTERRUPTED, EXIT_OK, arg_number, emit
from autonav.errors import AutonavError

EXIT_RUNS_FAILED = 1  # some runs errored or timed out (unsuccessful navigation is a result, not this)


def cmd_list(a: Any) -> int:
    from autonav.bench.suite import builtin_suites, parse_suite

    suites = [parse_suite(text, path=f"builtin:{name}").summary() for name, text in builtin_suites().items()]
    if a.json:
        emit(suites)
    else:
        for s in suites:
            sys.stdout.write(
                f"{s['name']:10s} {s['runs']:5d} runs  {s['worlds']:4d} worlds  "
                f"tasks: {', '.join(s['tasks'])}\n           {s['description']}\n"
            )
    return EXIT_OK


def cmd_generate(a: Any) -> int:
    from autonav.bench.families import ensure_world
    from autonav.bench.suite import load_suite

    suite = load_suite(a.suite)
    root = Path(a.out) / "worlds"
    index, refused = [], []
    for w in suite.worlds:
        try:
            ensure_world(root / w.key, w.family, w.params, w.seed, w.setup)
            index.append({"key": w.key, **w.spec, "stratum": w.stratum})
        except AutonavError as exc:
            refused.append({"key": w.key, "stratum": w.stratum, "reason": str(exc)})
            sys.stderr.write(f"autonav bench generate: {w.stratum} seed {w.seed}: generator refused: {exc}\n")
    root.mkdir(parents=True, exist_ok=True)
    (root / "index.json").write_text(
        json.dumps({"suite": suite.name, "worlds": index, "refused": refused}, indent=1) + "\n", encoding="utf-8"
    )
    result = {"suite": suite.name, "out": str(a.out), "worlds": len(index), "refused": len(refused)}
    if a.json:
        emit(result)
    else:
        sys.stdout.write(f"{len(index)} worlds written to {root} ({len(refused)} draws refused by their generator)\n")
    return EXIT_OK


def _progress(quiet: bool, t0: float):  # type: ignore[no-untyped-def]
    def show(r: dict[str, Any], i: int, n: int) -> None:
        if quiet:
            return
        width = 24
        bar = "#" * int(width * i / max(n, 1))
        ok = {True: "ok", False: "no", None: "--"}[r.get("ok")]
        what = " ".join(str(x) for x in (r["task"], r["stratum"], r.get("goal") or "", r.get("controller") or "") if x)
        sys.stderr.write(f"[{bar:<{width}}] {i}/{n} {time.perf_counter() - t0:7.1f}s {r['status']:<8} {ok} {what}\n")
        sys.stderr.flush()

    return show


def cmd_run(a: Any) -> int:
    from autonav.bench.execute import ExecSettings, run_suite
    from autonav.bench.suite import load_suite

    suite = load_suite(a.suite)
    if a.only:
        ids = set(a.only.split(","))
        unknown = ids - {p.id for p in suite.problems}
        if unknown:
            raise AutonavError(f"--only: no problem {', '.join(sorted(unknown))} in suite {suite.name}")
        suite = dataclasses.replace(suite, problems=tuple(p for p in suite.problems if p.id in ids))
    if a.tasks:
        kinds = set(a.tasks.split(","))
        have = {p.task.kind for p in suite.problems}
        if not kinds <= have:
            raise AutonavError(
                f"--tasks: suite {suite.name} has no {', '.join(sorted(kinds - have))} task "
                f"(it has {', '.join(sorted(have))})"
            )
        suite = dataclasses.replace(suite, problems=tuple(p for p in suite.problems if p.task.kind in kinds))
    es = ExecSettings(
        executor=a.executor, workers=a.workers, scheduler=a.scheduler, timeout_s=a.timeout, retry_failed=a.retry_failed
    )

    if a.executor == "dask" and not a.scheduler and not a.quiet:
        sys.stderr.write("autonav bench run: Dask LocalCluster on 127.0.0.1 (scheduler and dashboard on free ports)\n")
    t0 = time.perf_counter()
    try:  # SIGTERM stops like Ctrl-C (the CLI's handler): stored runs are kept
        res = run_suite(suite, a.out, es, on_record=_progress(a.quiet, t0), limit=a.limit)
    except KeyboardInterrupt:
        sys.stderr.write(f"autonav bench run: interrupted; finished runs are stored in {a.out} (run again to resume)\n")
        return EXIT_INTERRUPTED
    if a.json:
        emit(res.to_json())
    else:
        sys.stdout.write(
            f"{res.suite}: {res.done}/{res.runs} runs stored in {res.out} ({res.new} new, {res.failed} "
            f"errored or timed out, {res.skipped} on worlds the generator refused) in {res.seconds:.1f} s\n"
        )
    complete = res.done == res.runs if a.limit is None else True
    return EXIT_OK if complete and res.failed == 0 else EXIT_RUNS_FAILED


def cmd_report(a: Any) -> int:
    from autonav.bench.report import summarize, write_report

    path = write_report(a.out)
    if a.json:
        emit({**summarize(a.out), "report": str(path)})
    else:
        sys.stdout.write(f"{path}\n")
    return EXIT_OK


def cmd_compare(a: Any) -> int:
    from autonav.bench.report import compare

    res = compare(a.a, a.b)
    if a.json:
        emit(res)
        return EXIT_OK
    sys.stdout.write(f"{res['shared_problems']} shared problems (only A: {res['only_a']}, only B: {res['only_b']})\n")
    sys.stdout.write(
        f"{'family':10s} {'task':10s} {'ctrl':8s} {'n':>5s} {'A':>7s} {'B':>7s} {'B-A':>7s} "
        f"{'95% CI':>17s} {'P(B>A)':>7s}\n"
    )
    for g in res["groups"]:
        sys.stdout.write(
            f"{g['family']:10s} {g['task']:10s} {g['controller']:8s} {g['problems']:5d} "
            f"{g['rate_a']:7.3f} {g['rate_b']:7.3f} {g['difference']:+7.3f} "
            f"[{g['ci95'][0]:+.3f}, {g['ci95'][1]:+.3f}] {g['p_improvement']:7.3f}\n"
        )
    return EXIT_OK


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="benchmark suites: generated worlds with exact truth, Dask scale-out")
    bs = p.add_subparsers(dest="bench_command", required=True)

    q = bs.add_parser("list", help="the built-in suites")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_list)

    q = bs.add_parser("generate", help="write a suite's world folders and their truth files")
    q.add_argument("suite", metavar="SUITE_OR_FILE")
    q.add_argument("--out", required=True, metavar="DIR")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_generate)

    q = bs.add_parser("run", help="run a suite; exit 0 when every run finished, 1 when some errored, 2 bad input")
    q.add_argument("suite", metavar="SUITE_OR_FILE")
    q.add_argument("--out", required=True, metavar="DIR")
    q.add_argument("--executor", choices=EXECUTORS, default="serial")
    q.add_argument(
        "--workers", type=arg_number(1, 256, integer=True), default=1, help="processes or Dask workers (default 1)"
    )
    q.add_argument("--scheduler", default=None, metavar="ADDR", help="an existing Dask scheduler, tcp://HOST:PORT")
    q.add_argument(
        "--timeout",
        type=arg_number(0, 1e6, lo_open=True, unit="s"),
        default=None,
        metavar="S",
        help="wall-clock limit per run (suite's)",
    )
    q.add_argument("--retry-failed", action="store_true", help="run again the stored runs that errored or timed out")
    q.add_argument("--only", default=None, metavar="ID[,ID]", help="only these problem ids")
    q.add_argument(
        "--tasks", default=None, metavar="KIND[,KIND]", help="only these task kinds (centerline, plan, loop)"
    )
    q.add_argument(
        "--limit",
        type=arg_number(1, 1e9, integer=True),
        default=None,
        metavar="N",
        help="at most N units this call (a trial run)",
    )
    q.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_run)

    q = bs.add_parser("report", help="write DIR/report.html (rates with intervals, figures, failures)")
    q.add_argument("out", metavar="DIR")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_report)

    q = bs.add_parser("compare", help="B against A on the problems both ran")
    q.add_argument("a", metavar="DIR_A")
    q.add_argument("b", metavar="DIR_B")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_compare)
