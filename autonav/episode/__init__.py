"""Episodes: a closed-loop run as spec -> builder -> loop -> result.

- :mod:`~autonav.episode.spec`: :class:`EpisodeSpec`, plain data with a stable id;
- :mod:`~autonav.episode.assets`: :class:`WorldAssets`, per-world derived data built once;
- :mod:`~autonav.episode.builder`: :func:`build_episode`, parts from the spec or handed in;
- :mod:`~autonav.episode.loop`: :func:`run_loop` with a clock, an operator and sinks;
- :mod:`~autonav.episode.metrics` and :mod:`~autonav.episode.result`: the figures, as pure
  functions of the run's log, and the typed result whose JSON is ``autonav run --json``.
"""
