"""One seam: serial, local processes and a Dask LocalCluster give the same results."""

from __future__ import annotations

import pytest

from autonav.bench.execute import ExecSettings, run_suite
from autonav.bench.store import ResultStore
from autonav.bench.suite import parse_suite

# Fields that depend on where and when a run happened, not on what it computed.
VOLATILE = {
    "seconds",
    "peak_mem_mb",
    "worker",
    "experiment_id",
    "finished_at",
    "load_s",
    "centerline_s",
    "control_p50_ms",
    "control_p99_ms",
    "step_p50_ms",
    "step_p99_ms",
}


def _rows(out):
    st = ResultStore(out)
    try:
        return {r["problem_id"]: {k: v for k, v in r.items() if k not in VOLATILE} for r in st.rows()}
    finally:
        st.close()


@pytest.fixture(scope="module")
def serial_rows(tmp_path_factory):
    from tests.bench.conftest import TINY

    out = tmp_path_factory.mktemp("serial")
    res = run_suite(parse_suite(TINY), out)
    assert res.failed == 0 and res.done == res.runs
    return _rows(out)


@pytest.mark.parametrize("executor", ["process", "dask"])
def test_every_executor_gives_the_serial_results(serial_rows, tiny_text, tmp_path, executor):
    res = run_suite(parse_suite(tiny_text), tmp_path, ExecSettings(executor=executor, workers=2))
    assert (res.runs, res.done, res.new, res.failed) == (len(serial_rows), len(serial_rows), len(serial_rows), 0)
    rows = _rows(tmp_path)
    assert rows.keys() == serial_rows.keys()
    for pid, r in rows.items():
        assert r == serial_rows[pid], pid


def test_the_local_cluster_listens_on_loopback_only():
    from autonav.bench.execute import local_cluster

    with local_cluster(1) as cluster:
        addrs = [cluster.scheduler_address, *(w.worker_address for w in cluster.workers.values())]
        status = cluster.dashboard_link
    assert addrs and all(a.startswith("tcp://127.0.0.1:") for a in addrs)
    assert status.startswith("http://127.0.0.1:") and ":8787/" not in status
