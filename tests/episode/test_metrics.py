"""The safety metrics computed on a run's log (autonav/episode/metrics.py)."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.episode.metrics import lost_stops

DT = 0.1


def _times(n: int) -> list[float]:
    return [round(i * DT, 6) for i in range(n)]


def test_seen_throughout_has_no_lost_interval() -> None:
    t = _times(10)
    assert lost_stops(t, t, [5.0] * 10, 0.5) == (0, 0, None)


def test_stop_in_the_first_frame_past_the_timeout() -> None:
    t = _times(20)
    seen = [min(x, 0.3) for x in t]  # last seen at 0.3 s: lost from 0.8 s
    freq = [5.0 if x <= 0.8 + 1e-9 else 0.0 for x in t]  # stops at the frame at 0.9 s
    stops, missed, delay = lost_stops(t, seen, freq, 0.5)
    assert (stops, missed) == (1, 0)
    assert delay == pytest.approx(0.1)


def test_a_magnet_that_keeps_spinning_is_a_missed_stop() -> None:
    t = _times(20)
    seen = [min(x, 0.3) for x in t]
    stops, missed, delay = lost_stops(t, seen, [5.0] * 20, 0.5)
    assert (stops, missed, delay) == (1, 1, None)


def test_two_intervals_and_the_longest_delay() -> None:
    t = _times(40)
    seen = [x if x < 0.5 or 1.8 <= x < 2.0 else (0.4 if x < 1.8 else 1.9) for x in t]
    freq = np.full(40, 5.0)
    freq[10:18] = 0.0  # first interval: lost from 0.9 s, stopped at 1.0 s
    freq[27:] = 0.0  # second: lost from 2.4 s, stopped at 2.7 s
    stops, missed, delay = lost_stops(t, seen, list(freq), 0.5)
    assert (stops, missed) == (2, 0)
    assert delay == pytest.approx(0.3)


def test_never_seen_is_lost_from_the_first_frame() -> None:
    t = _times(5)
    stops, missed, delay = lost_stops(t, [None] * 5, [0.0] * 5, 0.5)
    assert (stops, missed, delay) == (1, 0, 0.0)
