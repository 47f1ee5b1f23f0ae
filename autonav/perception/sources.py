"""Frame sources: an image folder, a video file or camera (OpenCV), a DICOM cine file (pydicom).

Every source yields :class:`~autonav.messages.Frame` objects (uint8, dense objects dark) with
their time stamps, and raises :class:`~autonav.errors.FrameError` naming the file and the
problem for anything unreadable (missing, empty, truncated, corrupt) instead of a library
traceback.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from autonav.errors import FrameError
from autonav.messages import Frame

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".mpg", ".mpeg"}
DICOM_SUFFIXES = {".dcm", ".dicom"}


def _grey(img: np.ndarray, invert: bool) -> np.ndarray:
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        lo, hi = float(img.min()), float(img.max())
        img = np.zeros(img.shape, np.uint8) if hi <= lo else np.round((img - lo) / (hi - lo) * 255).astype(np.uint8)
    return 255 - img if invert else img


def image_folder(path: Path, fps: float, invert: bool = False) -> Iterator[Frame]:
    """Images in a folder, in name order, at ``fps`` frames per second."""
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise FrameError(f"{path}: no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in the folder")
    for i, f in enumerate(files):
        img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if img is None or img.size == 0:
            raise FrameError(f"{f}: not a readable image (corrupt or unsupported format)")
        yield Frame(_grey(img, invert), i / fps, i, i)


def video(source: str | int, invert: bool = False, fps: float | None = None) -> Iterator[Frame]:
    """A video file or a camera index, time stamps from the container's frame rate."""
    cap = cv2.VideoCapture(source)
    if not cap.isOpened():
        raise FrameError(f"{source}: cannot open video (missing, corrupt or unsupported codec)")
    rate = fps or cap.get(cv2.CAP_PROP_FPS) or 30.0
    declared = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    i = 0
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            yield Frame(_grey(img, invert), i / rate, i, i)
            i += 1
    finally:
        cap.release()
    if i == 0:
        raise FrameError(f"{source}: video holds no decodable frame")
    if isinstance(source, str) and declared and i < declared - 1:
        raise FrameError(f"{source}: video is truncated (decoded {i} of {declared} frames)")


def dicom(path: Path, invert: bool | None = None) -> Iterator[Frame]:
    """A multi-frame DICOM (XA/RF cine); MONOCHROME1 (low value = bright) is inverted to the display convention."""
    import pydicom
    from pydicom.errors import InvalidDicomError

    try:
        ds = pydicom.dcmread(str(path))
        arr = ds.pixel_array
    except (InvalidDicomError, AttributeError, ValueError, OSError, EOFError) as exc:
        raise FrameError(f"{path}: not a readable DICOM image ({type(exc).__name__}: {str(exc)[:120]})") from None
    frames = arr if arr.ndim == 3 and int(getattr(ds, "NumberOfFrames", 1)) > 1 else arr[None]
    t_ms = getattr(ds, "FrameTime", None)
    rate = 1000.0 / float(t_ms) if t_ms else float(getattr(ds, "CineRate", 15) or 15)
    # MONOCHROME2: high value = bright. X-ray display convention: dense (more attenuation) is dark.
    inv = (
        bool(invert) if invert is not None else getattr(ds, "PhotometricInterpretation", "MONOCHROME2") == "MONOCHROME1"
    )
    for i, f in enumerate(frames):
        yield Frame(_grey(np.asarray(f), inv), i / rate, i, i)


def open_source(spec: str, fps: float = 15.0, invert: bool = False) -> Iterator[Frame]:
    """Frames from a folder, video or DICOM path, or ``camera:N`` for a camera index."""
    if spec.startswith("camera:"):
        try:
            idx = int(spec.split(":", 1)[1])
        except ValueError:
            raise FrameError(f"{spec}: camera index must be an integer (camera:0)") from None
        return video(idx, invert)
    p = Path(spec)
    if p.is_dir():
        return image_folder(p, fps, invert)
    if not p.is_file():
        raise FrameError(f"{p}: no such file or folder")
    suf = p.suffix.lower()
    if suf in DICOM_SUFFIXES:
        return dicom(p, invert or None)
    if suf in VIDEO_SUFFIXES:
        return video(str(p), invert)
    if suf in IMAGE_SUFFIXES:
        return image_folder_single(p, invert)
    raise FrameError(f"{p}: unknown source type {suf!r} (folder, video {sorted(VIDEO_SUFFIXES)}, DICOM, camera:N)")


def image_folder_single(p: Path, invert: bool) -> Iterator[Frame]:
    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise FrameError(f"{p}: not a readable image (corrupt or unsupported format)")
    yield Frame(_grey(img, invert), 0.0, 0, 0)
