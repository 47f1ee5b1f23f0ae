"""The recorded replay's time-matched X-ray panel: frames kept during a run, and the page.

meshcat's recorded page animates the 3-D scene (robot, truth, magnet, trail so far); the
X-ray frame of each moment and a time readout are a 2-D panel beside it, driven by the
animation's clock. Frames are kept at a fixed spacing in simulated time with a cap on their
number (when full, every other one is dropped and the spacing doubles), so memory and the
page's size stay bounded for a run of any length.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from autonav.errors import SettingsError


@dataclass(frozen=True)
class ReplayFrame:
    """One moment of the replay's panel.

    Attributes
    ----------
    time_s : float
        Simulated time of the frame, s (the animation's clock runs in the same seconds).
    jpeg : bytes or None
        The X-ray frame as JPEG (None with truth perception or a dropped frame).
    text : str
        The readout of that moment (speeds, uncertainty, magnet distance, controller status).
    """

    time_s: float
    jpeg: bytes | None
    text: str


@dataclass(frozen=True)
class FrameStoreSettings:
    """How many frames the replay keeps and how finely.

    Attributes
    ----------
    capacity : int
        At most this many frames (a 400 px JPEG is about 30 kB).
    period_s : float
        The finest spacing in simulated time, s.
    width_px : int
        Frames wider than this are scaled down to it.
    """

    capacity: int = 160
    period_s: float = 0.25
    width_px: int = 400

    def __post_init__(self) -> None:
        if not (2 <= self.capacity <= 10_000):
            raise SettingsError(f"replay capacity must be in [2, 10000] frames, got {self.capacity}")
        if not (0.0 < self.period_s <= 60.0):
            raise SettingsError(f"replay period_s must be in (0, 60] s, got {self.period_s}")
        if not (32 <= self.width_px <= 4096):
            raise SettingsError(f"replay width_px must be in [32, 4096] px, got {self.width_px}")


class FrameStore:
    """Frames for the replay, evenly spread over the run, at most ``settings.capacity``."""

    def __init__(self, settings: FrameStoreSettings | None = None) -> None:
        self.settings = settings or FrameStoreSettings()
        self.period_s = self.settings.period_s
        self._frames: list[ReplayFrame] = []

    @property
    def frames(self) -> tuple[ReplayFrame, ...]:
        return tuple(self._frames)

    def wants(self, time_s: float) -> bool:
        """Whether a frame at ``time_s`` is kept (the first, then one per ``period_s``)."""
        if not self._frames:
            return True
        return time_s >= self._frames[-1].time_s + self.period_s - 1e-9

    def add(self, time_s: float, image: NDArray[np.uint8] | None, text: str) -> None:
        """Keep a frame: ``image`` (h, w) or (h, w, 3) uint8, px, or None."""
        import cv2

        jpeg = None
        if image is not None:
            img = np.asarray(image, np.uint8)
            if img.shape[1] > self.settings.width_px:
                h = max(1, int(round(img.shape[0] * self.settings.width_px / img.shape[1])))
                img = np.asarray(cv2.resize(img, (self.settings.width_px, h), interpolation=cv2.INTER_AREA), np.uint8)
            ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 80])
            jpeg = buf.tobytes() if ok else None
        self._frames.append(ReplayFrame(float(time_s), jpeg, text))
        if len(self._frames) > self.settings.capacity:
            # Full: keep every other frame (the first stays) and space new ones twice as far.
            self._frames = self._frames[::2]
            self.period_s *= 2.0


_OVERLAY_JS = """
(function () {
  var data = JSON.parse(document.getElementById("autonav-replay").textContent);
  var box = document.createElement("div");
  box.id = "autonav-xray";
  box.style.cssText = "position:fixed;left:8px;bottom:8px;background:rgba(15,15,15,0.9);color:#eee;" +
    "font:12px/1.35 monospace;padding:6px;border-radius:4px;z-index:10;max-width:40vw";
  var img = document.createElement("img");
  img.id = "autonav-xray-image";
  img.style.cssText = "display:block;max-width:100%;max-height:45vh";
  var clock = document.createElement("div");
  clock.id = "autonav-clock";
  clock.style.cssText = "font-size:15px;font-weight:bold;margin-top:4px";
  var info = document.createElement("div");
  info.style.whiteSpace = "pre";
  box.appendChild(img); box.appendChild(clock); box.appendChild(info);
  document.body.appendChild(box);
  var frames = data.frames, shown = -1, last = 0, wasPlaying = false;
  var m = /[#&]t=([0-9.]+)/.exec(location.hash);
  var seekTo = m ? parseFloat(m[1]) : null;
  function now(a) { var t = 0; for (var x of a.actions) t = Math.max(t, x.time); return t; }
  function pick(t) {
    var lo = 0, hi = frames.length - 1, k = 0;
    while (lo <= hi) { var mid = (lo + hi) >> 1; if (frames[mid][0] <= t + 1e-6) { k = mid; lo = mid + 1; } else hi = mid - 1; }
    return k;
  }
  function tick() {
    var a = viewer.animator;
    if (seekTo !== null && a.actions.length) { a.pause(); a.seek(seekTo); seekTo = null; }
    var t = now(a);
    // meshcat rewinds to the start when the animation ends: stay on the last moment instead.
    if (wasPlaying && !a.playing && last > a.duration - 0.25) { a.seek(a.duration); t = a.duration; }
    wasPlaying = a.playing; last = t;
    if (frames.length) {
      var i = pick(t);
      if (i !== shown) {
        shown = i;
        if (frames[i][1]) { img.src = frames[i][1]; img.style.display = "block"; } else img.style.display = "none";
        info.textContent = frames[i][2];
      }
    }
    clock.textContent = "t = " + t.toFixed(2) + " s of " + data.duration_s.toFixed(2) + " s";
  }
  tick();
  setInterval(tick, 50);
})();
"""


def replay_html(scene_html: str, frames: tuple[ReplayFrame, ...] | list[ReplayFrame], duration_s: float) -> str:
    """meshcat's static page with the time-matched X-ray panel and clock added.

    The page opens playing; ``page.html#t=12.5`` opens it paused at 12.5 s.
    """
    payload = {
        "duration_s": float(duration_s),
        "frames": [
            [
                round(f.time_s, 4),
                ("data:image/jpeg;base64," + base64.b64encode(f.jpeg).decode("ascii")) if f.jpeg else None,
                f.text,
            ]
            for f in frames
        ],
    }
    blob = json.dumps(payload).replace("</", "<\\/")
    extra = f'<script id="autonav-replay" type="application/json">{blob}</script>\n<script>{_OVERLAY_JS}</script>\n'
    i = scene_html.rfind("</body>")
    if i < 0:
        return scene_html + extra
    return scene_html[:i] + extra + scene_html[i:]


def replay_frames(html: str) -> list[tuple[float, bytes | None, str]]:
    """The panel's frames from a recorded page: (time s, JPEG or None, readout) each."""
    start = html.find('<script id="autonav-replay" type="application/json">')
    if start < 0:
        return []
    start = html.index(">", start) + 1
    end = html.index("</script>", start)
    data = json.loads(html[start:end])
    out = []
    for t, src, text in data["frames"]:
        jpeg = base64.b64decode(src.split(",", 1)[1]) if src else None
        out.append((float(t), jpeg, str(text)))
    return out
