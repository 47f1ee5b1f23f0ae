"""The replay's frame store and page, without a browser (tests/viz/test_browser.py opens them)."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.errors import SettingsError
from autonav.viz.replay import FrameStore, FrameStoreSettings, replay_frames, replay_html


def _frame(value: int) -> np.ndarray:
    return np.full((48, 64), value, np.uint8)


def test_store_keeps_one_frame_per_period():
    store = FrameStore(FrameStoreSettings(capacity=100, period_s=0.25))
    for k in range(60):  # 15 fps for 4 s
        t = k / 15
        if store.wants(t):
            store.add(t, _frame(k), f"k={k}")
    times = np.array([f.time_s for f in store.frames])
    assert times[0] == 0.0
    assert np.all(np.diff(times) >= 0.25 - 1e-9) and np.all(np.diff(times) < 0.25 + 1 / 15 + 1e-9)
    assert len(times) == 15  # every 4th frame (0.267 s apart)


def test_store_stays_within_capacity_for_a_long_run():
    store = FrameStore(FrameStoreSettings(capacity=20, period_s=0.25))
    n_added = 0
    for k in range(15 * 600):  # 10 minutes at 15 fps
        t = k / 15
        if store.wants(t):
            store.add(t, None, "")
            n_added += 1
        assert len(store.frames) <= 20
    times = np.array([f.time_s for f in store.frames])
    # Spread over the whole run, evenly: the spacing doubled until 20 frames cover 600 s.
    assert times[0] == 0.0 and times[-1] > 500.0
    gaps = np.diff(times)
    assert gaps.max() < 2.2 * gaps.min()
    assert store.period_s >= 600.0 / 20 / 2


def test_store_scales_wide_frames_down():
    store = FrameStore(FrameStoreSettings(width_px=100))
    store.add(0.0, np.zeros((300, 400), np.uint8), "")
    import cv2

    img = cv2.imdecode(np.frombuffer(store.frames[0].jpeg, np.uint8), cv2.IMREAD_UNCHANGED)
    assert img.shape[:2] == (75, 100)


@pytest.mark.parametrize("field,value", [("capacity", 1), ("period_s", 0.0), ("width_px", 8)])
def test_store_settings_are_validated(field, value):
    with pytest.raises(SettingsError, match=field):
        FrameStoreSettings(**{field: value})


def test_page_carries_the_frames_and_survives_script_text():
    store = FrameStore()
    store.add(0.0, _frame(10), "speed 1 mm/s")
    store.add(0.5, None, "lost </script> here")  # a readout can never end the page's script
    page = replay_html("<html><body><div></div></body></html>", store.frames, 0.5)
    assert page.count("</script>") == 2
    assert page.index("autonav-replay") < page.index("</body>")
    back = replay_frames(page)
    assert [(t, text) for t, _j, text in back] == [(0.0, "speed 1 mm/s"), (0.5, "lost </script> here")]
    assert back[0][1] == store.frames[0].jpeg and back[1][1] is None
    assert replay_frames("<html></html>") == []
