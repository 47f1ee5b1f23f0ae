"""The planning benchmark suite: generated worlds with exact truth, tasks, storage, execution, reports.

- :mod:`~autonav.bench.families`: the world families (maze, cones, murray, tube) and their truth;
- :mod:`~autonav.bench.suite`: suite files (TOML) -> problems with stable ids;
- :mod:`~autonav.bench.tasks`: one problem run (centerline, plan, loop) -> a record of metrics;
- :mod:`~autonav.bench.store`: ``results.sqlite`` (OMPL-like tables) and ``runs.csv``, resumable;
- :mod:`~autonav.bench.execute`: serial, local processes or Dask, through one seam;
- :mod:`~autonav.bench.stats`, :mod:`~autonav.bench.report`: intervals, profiles, the HTML report
  and the comparison of two result folders.
"""

# The executors a suite runs on (here, not in execute.py, so the CLI's parser is built without
# importing the benchmark's machinery).
EXECUTORS = ("serial", "process", "dask")
