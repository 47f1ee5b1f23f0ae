"""X-ray frames with overlays to an MP4 file (a :class:`~autonav.runner.RunSink`), as the seed did.

Drawn on each frame: the detector's bounding box and centre (orange), the tracker's estimate
(blue) and the truth (green) projected into the image, the planned route (magenta), and a line
of text with time, the seed's three speeds and the frame->command latency.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from autonav.errors import SettingsError

BAND_PX = 40  # height of the text band above each frame


class VideoSink:
    """Writes the run's X-ray frames with overlays (OpenCV, mp4v codec)."""

    def __init__(self, path: str | Path, fps: float | None = None) -> None:
        from autonav.fileio import check_writable

        self.path = Path(path)
        if self.path.suffix.lower() not in (".mp4", ".avi"):
            raise SettingsError(f"{self.path}: video must be .mp4 or .avi")
        check_writable(self.path, "video")  # before the run, not after it
        self._tmp: Path | None = None
        self.fps = fps
        self._w: Any = None
        self._cal: Any = None
        self._route_px: np.ndarray | None = None
        self.frames = 0

    def start(self, world: Any, route: Any, calibration: Any) -> None:
        self._cal = calibration
        self.fps = self.fps or world.imaging.pulse_rate_pps
        self._set_route(route)

    def _set_route(self, route: Any) -> None:
        if route is not None and self._cal is not None:
            self._route_px = np.round(self._cal.twin_to_image(route.points_mm)).astype(np.int32)

    def frame(self, rec: Any) -> None:
        if rec.frame is None:
            return
        if rec.step.replanned:
            self._set_route(rec.route)
        img = cv2.cvtColor(np.asarray(rec.frame.image), cv2.COLOR_GRAY2BGR)
        if self._w is None:
            h, w = img.shape[:2]
            h += BAND_PX  # the text band above the frame
            from autonav.fileio import temp_beside

            fourcc = cv2.VideoWriter_fourcc(*"mp4v")  # type: ignore[attr-defined]
            self._tmp = temp_beside(self.path)  # renamed over the path when complete
            self._w = cv2.VideoWriter(str(self._tmp), fourcc, float(self.fps or 15.0), (w, h))
            if not self._w.isOpened():
                self._tmp.unlink(missing_ok=True)
                raise SettingsError(f"{self.path}: cannot open the video for writing")
        if self._route_px is not None:
            cv2.polylines(img, [self._route_px.reshape(-1, 1, 2)], False, (200, 0, 200), 1, cv2.LINE_AA)
        loc = rec.step.localization
        if loc is not None and loc.detection.center_px is not None:
            x0, y0, x1, y1 = (int(round(v)) for v in loc.detection.bbox_px)
            cv2.rectangle(img, (x0, y0), (x1, y1), (0, 165, 255), 1)
            c = loc.detection.center_px
            cv2.drawMarker(img, (int(round(c[0])), int(round(c[1]))), (0, 165, 255), cv2.MARKER_CROSS, 8, 1)
        if rec.step.estimate.valid and self._cal is not None:
            e = self._cal.twin_to_image(rec.step.estimate.position_mm[None])[0]
            cv2.circle(img, (int(round(e[0])), int(round(e[1]))), 4, (255, 90, 30), 1, cv2.LINE_AA)
        if self._cal is not None:
            truth = rec.frame_truth if getattr(rec, "frame_truth", None) is not None else rec.truth
            t = self._cal.twin_to_image(truth.robot_position_mm[None])[0]
            cv2.circle(img, (int(round(t[0])), int(round(t[1]))), 2, (40, 200, 40), -1)
        v = rec.velocities_mm_s
        txt = (
            f"t {rec.step.time_s:6.2f}s  v {v.get('instant_mm_s', 0):.2f} 1s {v.get('avg_1s_mm_s', 0):.2f} "
            f"10s {v.get('avg_10s_mm_s', 0):.2f} mm/s  {rec.step.timings_ms['total']:.1f} ms"
        )
        # The text goes on a dark band above the image, not over it (it hid a fiducial, and
        # yellow on the phantom's pale grey was hard to read).
        band = np.full((BAND_PX, img.shape[1], 3), 30, np.uint8)
        cv2.putText(band, txt, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        if rec.step.safety_hold:
            cv2.putText(
                band, f"HOLD: {rec.step.safety_hold[:60]}", (6, 34), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (80, 80, 255), 1
            )
        self._w.write(np.vstack([band, img]))
        self.frames += 1

    def close(self, summary: dict[str, Any]) -> None:
        """Finish the file: every frame written so far (also after an interrupt), renamed into place."""
        from autonav.fileio import commit

        if self._w is not None:
            self._w.release()
            self._w = None
            if self._tmp is not None:
                commit(self._tmp, self.path)
                self._tmp = None
