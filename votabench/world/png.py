"""A lossless PNG encoder for rendered observations: about 2x faster than Pillow's, at about its size.

Pillow's encoder tries the five PNG row filters on every row and keeps the best: on a 448x448 RGB
observation that choice costs more than the compression itself (2.6 ms a frame at zlib level 1). A
rendered observation is flat colour and anti-aliased text, where the "Sub" filter (each byte minus the
one a pixel to its left) turns almost every byte to zero: one filter for all rows, computed with numpy,
then deflate at level 1 gives about the size Pillow's level 1 gives. The deflate is ISA-L's when the
``isal`` wheel is installed (0.1 ms for a frame's 600 KB of rows, against zlib's 1.0 ms; the same stream
format), else zlib's: an observation is encoded in about 0.5-1.5 ms with it, 1.2-2.5 ms without
(docs/performance.md, "Rendering"). Any PNG decoder reads the result; the pixels are the same.
"""

from __future__ import annotations

import io
import struct
import zlib
from types import ModuleType
from typing import Any

import numpy as np

_deflate: ModuleType
try:  # ISA-L's deflate (the `isal` wheel, in the openai extra): the same zlib stream, about 9x faster here
    from isal import isal_zlib as _deflate
except ImportError:  # without the wheel: the standard library's (a test runs both)
    _deflate = zlib

# PNG colour types of the 8-bit modes encoded here: grey, RGB, RGBA.
_COLOUR_TYPE = {"L": (0, 1), "RGB": (2, 3), "RGBA": (6, 4)}
LEVEL = 1  # zlib level: 6 makes an observation about 25 % smaller for 3x the time
_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def compress(data: bytes, level: int = LEVEL) -> bytes:
    """A zlib stream of ``data``: ISA-L's deflate where the ``isal`` wheel is installed (levels 0-3; a
    higher level is clamped to 3), else the standard library's."""
    if _deflate is zlib:
        return zlib.compress(data, level)
    return bytes(_deflate.compress(data, min(level, 3)))


def encode_png(image: Any, level: int = LEVEL) -> bytes:
    """``image`` (a PIL image) as PNG bytes: the Sub filter on every row, zlib at ``level``. Modes other
    than L, RGB and RGBA go through Pillow's encoder."""
    mode = image.mode
    if mode not in _COLOUR_TYPE:
        buf = io.BytesIO()
        image.save(buf, format="PNG", compress_level=level)
        return buf.getvalue()
    colour_type, channels = _COLOUR_TYPE[mode]
    width, height = image.size
    pixels = np.asarray(image, dtype=np.uint8).reshape(height, width * channels)
    rows = np.empty((height, width * channels + 1), dtype=np.uint8)
    rows[:, 0] = 1  # filter type 1 (Sub) on every row
    rows[:, 1 : 1 + channels] = pixels[:, :channels]
    np.subtract(pixels[:, channels:], pixels[:, :-channels], out=rows[:, 1 + channels :])  # mod 256
    header = struct.pack(">IIBBBBB", width, height, 8, colour_type, 0, 0, 0)
    return b"".join(
        (
            _SIGNATURE,
            _chunk(b"IHDR", header),
            _chunk(b"IDAT", compress(rows.tobytes(), level)),
            _chunk(b"IEND", b""),
        )
    )
