"""Run a suite through one seam: serial, local processes, or Dask distributed.

Every executor gets the same *units* (:func:`units`: the centerline and plan problems of one
world together, each loop problem alone) and calls the same function on them,
:func:`~autonav.bench.tasks.run_unit`; only where it runs differs. Results come back as they
complete and are written at once (:class:`~autonav.bench.store.ResultStore`), so killing a
suite loses only the runs in flight, and running it again skips what is stored.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from autonav.bench import EXECUTORS
from autonav.bench.store import ResultStore
from autonav.bench.suite import Problem, Suite
from autonav.bench.tasks import run_unit, worker_failed
from autonav.errors import SettingsError

Unit = list[dict[str, Any]]


@dataclass(frozen=True)
class ExecSettings:
    """How to run a suite.

    Attributes
    ----------
    executor : {"serial", "process", "dask"}
    workers : int
        Processes (``process``) or Dask workers of a ``LocalCluster`` (one thread each).
    scheduler : str or None
        ``tcp://HOST:PORT`` of an existing Dask scheduler (then ``workers`` is not used).
    timeout_s : float or None
        Wall-clock limit per run (the suite's when None).
    retries : int or None
        Re-runs of a unit whose worker was lost (the suite's when None).
    retry_failed : bool
        Run again the stored runs that errored or timed out.
    """

    executor: str = "serial"
    workers: int = 1
    scheduler: str | None = None
    timeout_s: float | None = None
    retries: int | None = None
    retry_failed: bool = False

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise SettingsError(f"unknown executor {self.executor!r} (known: {', '.join(EXECUTORS)})")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or not 1 <= self.workers <= 512:
            raise SettingsError(f"workers must be an integer in [1, 512], got {self.workers!r}")
        if self.scheduler is not None and self.executor != "dask":
            raise SettingsError("--scheduler needs --executor dask")
        if self.scheduler is not None and not self.scheduler.startswith(("tcp://", "tls://", "inproc://")):
            raise SettingsError(f"scheduler address {self.scheduler!r}: expected tcp://HOST:PORT")
        if self.timeout_s is not None and not self.timeout_s > 0:
            raise SettingsError(f"timeout_s must be positive, got {self.timeout_s}")
        if self.retries is not None and self.retries < 0:
            raise SettingsError(f"retries must be >= 0, got {self.retries}")


@dataclass(frozen=True)
class SuiteRun:
    """What ``autonav bench run --json`` prints (the contract: these keys, extended never renamed)."""

    suite: str
    out: str
    runs: int
    done: int
    new: int
    failed: int
    seconds: float
    skipped: int = 0
    experiment_id: int = 0

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def units(problems: Sequence[Problem]) -> list[Unit]:
    """Group problems into units: one per world for centerline + plan (sharing its centerline), one per loop run.

    The world units come first (cheap and many), then the loops in rounds of seeds: every world,
    controller and fault set with the first seed, then with the next, so that a suite stopped
    early has sampled every stratum and fault alike.
    """
    by_world: dict[str, Unit] = {}
    loops: list[tuple[int, int, Unit]] = []
    for i, p in enumerate(problems):
        d = p.to_json()
        if p.task.kind in ("loop", "assist"):
            loops.append((p.task.seed, i, [d]))
        else:
            by_world.setdefault(p.world.key, []).append(d)
    for u in by_world.values():  # the centerline first: it times the extraction the plans reuse
        u.sort(key=lambda d: d["task"]["kind"] != "centerline")
    return [*by_world.values(), *(u for _, _, u in sorted(loops, key=lambda t: (t[0], t[1])))]


# Each executor yields (unit, its records) as units complete, or (unit, the exception) when the
# unit's worker itself failed (a crashed process, a lost Dask worker after its retries).
Outcome = tuple[Unit, "list[dict[str, Any]] | BaseException"]
Call = Callable[[Unit], list[dict[str, Any]]]


def _serial(todo: list[Unit], call: Call, _: ExecSettings) -> Iterator[Outcome]:
    for u in todo:
        yield u, call(u)


def _process(todo: list[Unit], call: Call, es: ExecSettings) -> Iterator[Outcome]:
    # "spawn": a clean interpreter per worker (no inherited threads or onnxruntime state).
    with ProcessPoolExecutor(max_workers=es.workers, mp_context=get_context("spawn")) as pool:
        futs = {pool.submit(call, u): u for u in todo}
        try:
            for f in as_completed(futs):
                exc = f.exception()
                yield futs[f], exc if exc is not None else f.result()
        finally:
            for f in futs:
                f.cancel()


def local_cluster(workers: int) -> Any:
    """A Dask ``LocalCluster`` on loopback only: processes (the solvers hold the GIL), one thread each.

    The scheduler's HTTP status server takes a free loopback port (not 8787 on every interface, and
    no clash when two suites run at once).
    """
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address="127.0.0.1:0",
        silence_logs=logging.CRITICAL,
    )


def _dask(todo: list[Unit], call: Call, es: ExecSettings) -> Iterator[Outcome]:
    from distributed import Client
    from distributed import as_completed as dask_completed

    cluster = None
    if es.scheduler:
        try:
            client = Client(es.scheduler, timeout=30)
        except OSError as exc:
            raise SettingsError(f"cannot reach the Dask scheduler at {es.scheduler}: {exc}") from None
    else:
        cluster = local_cluster(es.workers)
        client = Client(cluster)
    try:
        retries = es.retries if es.retries is not None else 1
        futs = {client.submit(call, u, pure=False, retries=retries): i for i, u in enumerate(todo)}
        try:
            for f in dask_completed(list(futs)):
                err = f.exception()
                yield todo[futs[f]], err if err is not None else f.result()
        finally:
            client.cancel(list(futs))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


_RUNNERS = {"serial": _serial, "process": _process, "dask": _dask}


class _Call:
    """``run_unit`` with the output folder and the time limit bound (picklable for processes and Dask)."""

    def __init__(self, worlds_dir: str, timeout_s: float | None) -> None:
        self.worlds_dir, self.timeout_s = worlds_dir, timeout_s

    def __call__(self, unit: Unit) -> list[dict[str, Any]]:
        return run_unit(unit, self.worlds_dir, self.timeout_s)


def run_suite(
    suite: Suite,
    out: str | Path,
    settings: ExecSettings | None = None,
    on_record: Callable[[Mapping[str, Any], int, int], None] | None = None,
    limit: int | None = None,
) -> SuiteRun:
    """Run the suite's problems not yet stored under ``out``; returns the counts (``bench run --json``).

    Parameters
    ----------
    on_record : callable(record, finished, total), optional
        Called after each run is stored (the command line's progress bar).
    limit : int, optional
        Run at most this many units (for tests and trial runs).
    """
    es = settings or ExecSettings()
    t0 = time.perf_counter()
    store = ResultStore(out)
    try:
        store.add_configs(suite.problems)
        have = store.finished(es.retry_failed)
        todo_problems = [p for p in suite.problems if p.id not in have]
        todo = units(todo_problems)[:limit] if limit is not None else units(todo_problems)
        exp = store.begin(suite, es.executor if not es.scheduler else f"dask@{es.scheduler}", es.workers)
        call = _Call(str(Path(out) / "worlds"), es.timeout_s or suite.timeout_s)
        done_before = len(suite.problems) - len(todo_problems)
        new = failed = 0
        try:
            for unit, recs in _RUNNERS[es.executor](todo, call, es):
                if isinstance(recs, BaseException):
                    recs = worker_failed(unit, recs)
                for r in recs:
                    store.record(r, exp)
                    new += 1
                    failed += r["status"] in ("error", "timeout")
                    if on_record is not None:
                        on_record(r, done_before + new, len(suite.problems))
        finally:
            store.end(exp, time.perf_counter() - t0, new, failed)
        ids = {p.id for p in suite.problems}
        rows = [r for r in store.rows() if r["problem_id"] in ids]
        return SuiteRun(
            suite=suite.name,
            out=str(out),
            runs=len(suite.problems),
            done=len(rows),
            new=new,
            failed=sum(1 for r in rows if r["status"] in ("error", "timeout")),
            seconds=round(time.perf_counter() - t0, 3),
            skipped=sum(1 for r in rows if r["status"] == "invalid-world"),
            experiment_id=exp,
        )
    finally:
        store.close()
