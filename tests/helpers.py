"""Small builders of bad inputs shared by the tests."""

from __future__ import annotations

import struct
import zlib


def png_claiming(width_px: int, height_px: int) -> bytes:
    """A PNG whose header claims ``width_px`` x ``height_px`` (8-bit grey) over a few bytes of data."""

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width_px, height_px, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


# Headless Chromium as the browser tests start it: no GPU, no sandbox (root in CI), and none of
# the background connections this closed network refuses.
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
)
