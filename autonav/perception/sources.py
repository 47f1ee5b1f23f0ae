"""Frame sources: an image folder, a video file or camera (OpenCV), a DICOM cine file (pydicom).

Every source yields :class:`~autonav.messages.Frame` objects (uint8, dense objects dark) with
their time stamps, and raises :class:`~autonav.errors.FrameError` naming the file and the
problem for anything unreadable (missing, empty, truncated, corrupt) instead of a library
traceback.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from autonav.errors import FrameError
from autonav.messages import Frame

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".mpg", ".mpeg"}
DICOM_SUFFIXES = {".dcm", ".dicom"}


MAX_FILE_BYTES = 1 << 30  # an image or DICOM file over 1 GiB is refused before it is read
MAX_DICOM_PIXEL_BYTES = 2 << 30  # decoded pixel data of one DICOM cine
MAX_CAMERA_INDEX = 63


def _grey(img: np.ndarray, invert: bool, name: str = "frame") -> np.ndarray:
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype.kind == "b":
        img = img.astype(np.uint8) * 255
    if img.dtype.kind == "f":
        bad = ~np.isfinite(img)
        if bad.any():
            raise FrameError(f"{name}: {int(bad.sum())} of {img.size} pixels are NaN or infinite")
    if img.dtype != np.uint8:
        lo, hi = float(img.min()), float(img.max())
        img = np.zeros(img.shape, np.uint8) if hi <= lo else np.round((img - lo) / (hi - lo) * 255).astype(np.uint8)
    return 255 - img if invert else img


@contextlib.contextmanager
def quiet_opencv() -> Iterator[None]:
    """OpenCV's own warnings (codec, V4L2, FFmpeg) off: our errors name the problem instead."""
    # FFmpeg logs straight to stderr ("moov atom not found"); OpenCV reads this when it first
    # opens a video. A value the user set is kept.
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is None:  # pragma: no cover - every opencv-python build has it
        yield
        return
    old = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        logging.setLogLevel(old)


def read_image(path: str | Path) -> np.ndarray:
    """One image file as an array (grey uint8/uint16/float32, or colour as grey), checked first.

    The header is read before any pixel is decoded, so an image over the size limit
    (:data:`autonav.validate.MAX_IMAGE_PIXELS`) is refused without allocating it; the whole
    file must decode (a truncated JPEG or PNG is refused, not shown half grey).

    Parameters
    ----------
    path : path
        PNG, JPEG, BMP, TIFF or PGM file.

    Returns
    -------
    image : (h, w) array, px
        uint8 or uint16 grey levels, or float32 for floating-point TIFFs.

    Raises
    ------
    FrameError
        Missing, empty, over the size limits, truncated, corrupt or unsupported.
    """
    import warnings

    from PIL import Image, UnidentifiedImageError

    from autonav.errors import SettingsError
    from autonav.validate import MAX_IMAGE_PIXELS, image_size, input_file

    p = input_file(path, "image", MAX_FILE_BYTES, FrameError)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Pillow's decompression-bomb warning: our own limit decides
        Image.MAX_IMAGE_PIXELS = None
        try:
            with Image.open(p) as im:
                w, h = im.size
                try:
                    image_size(str(p), w, h, error=FrameError)
                except SettingsError as exc:  # pragma: no cover - image_size raises FrameError here
                    raise FrameError(str(exc)) from None
                im.load()  # decodes everything: raises on a truncated or corrupt file
                if im.mode in ("L", "I;16", "I;16B", "I;16L", "F"):
                    arr = np.array(im)
                elif im.mode == "I":
                    arr = np.array(im).astype(np.float32)
                elif im.mode == "1":
                    arr = np.array(im.convert("L"))
                else:  # colour, palette, alpha: as grey (ITU-R 601 luma)
                    arr = np.array(im.convert("L"))
        except FrameError:
            raise
        except (UnidentifiedImageError, OSError, ValueError, SyntaxError, EOFError) as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise FrameError(f"{p}: not a readable image ({why})") from None
    if arr.size == 0 or arr.size > MAX_IMAGE_PIXELS:
        raise FrameError(f"{p}: image has {arr.size} pixels")
    if arr.dtype.byteorder == ">":
        arr = arr.astype(arr.dtype.newbyteorder("="))
    return arr


def image_folder(path: Path, fps: float, invert: bool = False) -> Iterator[Frame]:
    """Images in a folder, in name order, at ``fps`` frames per second."""
    from autonav.validate import MAX_FPS, number

    number("fps", fps, 0, MAX_FPS, lo_open=True, unit="fps", error=FrameError)
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not files:
        raise FrameError(f"{path}: no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in the folder")
    for i, f in enumerate(files):
        yield Frame(_grey(read_image(f), invert, str(f)), i / fps, i, i)


def video(source: str | int, invert: bool = False, fps: float | None = None) -> Iterator[Frame]:
    """A video file or a camera index, time stamps from the container's frame rate."""
    from autonav.validate import MAX_FPS, image_size

    with quiet_opencv():
        cap = cv2.VideoCapture(source)
    name = f"camera:{source}" if isinstance(source, int) else str(source)
    if not cap.isOpened():
        what = "camera" if isinstance(source, int) else "video (missing, corrupt or unsupported codec)"
        raise FrameError(f"{name}: cannot open {what}")
    w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
    if w and h:
        try:
            image_size(name, w, h, error=FrameError)
        except FrameError:
            cap.release()
            raise
    rate = fps or cap.get(cv2.CAP_PROP_FPS) or 30.0
    if not (math.isfinite(rate) and 0 < rate <= MAX_FPS):
        rate = 30.0  # a container's nonsense rate (0, NaN, 90000): time stamps at 30 fps
    declared = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    i = 0
    try:
        while True:
            with quiet_opencv():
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

    from autonav.validate import input_file

    input_file(path, "DICOM file", MAX_FILE_BYTES, FrameError)
    try:
        ds = pydicom.dcmread(str(path))
        rows, cols = int(getattr(ds, "Rows", 0) or 0), int(getattr(ds, "Columns", 0) or 0)
        n = int(getattr(ds, "NumberOfFrames", 1) or 1)
        bits = int(getattr(ds, "BitsAllocated", 16) or 16)
        if rows and cols:
            from autonav.validate import image_size

            image_size(str(path), cols, rows, error=FrameError)
            if n * rows * cols * max(1, bits // 8) > MAX_DICOM_PIXEL_BYTES:
                raise FrameError(
                    f"{path}: {n} frames of {cols} x {rows} px is over the {MAX_DICOM_PIXEL_BYTES >> 30} GiB limit"
                )
        arr = ds.pixel_array
    except FrameError:
        raise
    except (InvalidDicomError, AttributeError, ValueError, TypeError, OSError, EOFError, RuntimeError) as exc:
        raise FrameError(f"{path}: not a readable DICOM image ({type(exc).__name__}: {str(exc)[:120]})") from None
    frames = arr if arr.ndim == 3 and int(getattr(ds, "NumberOfFrames", 1)) > 1 else arr[None]
    try:
        t_ms = float(getattr(ds, "FrameTime", 0) or 0)
        rate = 1000.0 / t_ms if t_ms > 0 else float(getattr(ds, "CineRate", 15) or 15)
    except (TypeError, ValueError):
        rate = 15.0
    if not (math.isfinite(rate) and 0 < rate <= 1000):
        rate = 15.0
    # MONOCHROME2: high value = bright. X-ray display convention: dense (more attenuation) is dark.
    inv = (
        bool(invert) if invert is not None else getattr(ds, "PhotometricInterpretation", "MONOCHROME2") == "MONOCHROME1"
    )
    for i, f in enumerate(frames):
        yield Frame(_grey(np.asarray(f), inv, str(path)), i / rate, i, i)


def open_source(spec: str, fps: float = 15.0, invert: bool = False) -> Iterator[Frame]:
    """Frames from a folder, video or DICOM path, or ``camera:N`` for a camera index."""
    if spec.startswith("camera:"):
        try:
            idx = int(spec.split(":", 1)[1])
        except ValueError:
            raise FrameError(f"{spec}: camera index must be an integer (camera:0)") from None
        if not 0 <= idx <= MAX_CAMERA_INDEX:
            raise FrameError(f"{spec}: camera index must be in [0, {MAX_CAMERA_INDEX}]")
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
    yield Frame(_grey(read_image(p), invert, str(p)), 0.0, 0, 0)
