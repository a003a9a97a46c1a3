"""8-bit PNG images written and read with zlib alone: grey pictures of matrices, coloured by a palette.

A report's matrices are stored as grey PNGs (one byte a pixel, the value's level) and drawn in
colour by giving the same pixels a palette: a palette PNG's image data is byte for byte a grey
PNG's, so colouring a stored picture rewrites its header and adds a ``PLTE`` chunk, without
decompressing it.

Public API
----------
- :func:`gray_png` : ``uint8 [h, w]`` -> PNG bytes (8-bit greyscale).
- :func:`read_gray_png` : what :func:`gray_png` wrote -> ``uint8 [h, w]``.
- :func:`with_palette` : a grey PNG of :func:`gray_png` as a palette PNG (``uint8 [256, 3]``).
- :func:`palette_png` : ``uint8 [h, w]`` and a palette -> PNG bytes.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

from pipeline.errors import ParameterError

__all__ = ["gray_png", "palette_png", "read_gray_png", "with_palette"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_GRAY, _PALETTE = 0, 3


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def _ihdr(h: int, w: int, colour: int) -> bytes:
    return _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, colour, 0, 0, 0))


def gray_png(pixels: np.ndarray, *, level: int = 6) -> bytes:
    """An 8-bit greyscale PNG of ``pixels`` (``uint8 [h, w]``, row 0 on top)."""
    px = np.asarray(pixels)
    if px.ndim != 2 or px.dtype != np.uint8 or 0 in px.shape:
        raise ParameterError(f"pixels dtype={px.dtype}, shape={px.shape!r}: must be uint8 [h >= 1, w >= 1]")
    h, w = px.shape
    raw = np.zeros((h, w + 1), dtype=np.uint8)  # filter byte 0 (none) before every row
    raw[:, 1:] = px
    return _SIGNATURE + _ihdr(h, w, _GRAY) + _chunk(b"IDAT", zlib.compress(raw.tobytes(), level)) + _chunk(b"IEND", b"")


def _chunks(png: bytes):
    if not png.startswith(_SIGNATURE):
        raise ParameterError("not a PNG (its signature is missing)")
    pos = len(_SIGNATURE)
    while pos + 8 <= len(png):
        (n,) = struct.unpack(">I", png[pos : pos + 4])
        kind = png[pos + 4 : pos + 8]
        yield kind, png[pos + 8 : pos + 8 + n]
        pos += 12 + n


def _header(png: bytes) -> tuple[int, int, int]:
    kinds = list(_chunks(png))
    if not kinds or kinds[0][0] != b"IHDR":
        raise ParameterError("PNG without an IHDR chunk")
    w, h, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", kinds[0][1])
    if depth != 8 or colour != _GRAY or interlace:
        raise ParameterError(f"PNG of depth {depth}, colour type {colour}, interlace {interlace}: only 8-bit grey is read")
    return h, w, colour


def read_gray_png(png: bytes) -> np.ndarray:
    """The pixels of an 8-bit greyscale, non-interlaced PNG whose rows are unfiltered (what
    :func:`gray_png` writes)."""
    h, w, _ = _header(png)
    data = zlib.decompress(b"".join(d for k, d in _chunks(png) if k == b"IDAT"))
    raw = np.frombuffer(data, dtype=np.uint8)
    if raw.size != h * (w + 1):
        raise ParameterError(f"PNG image data of {raw.size} bytes, {h} rows of {w} pixels need {h * (w + 1)}")
    raw = raw.reshape(h, w + 1)
    if raw[:, 0].any():
        raise ParameterError("PNG rows are filtered: only unfiltered rows (gray_png's) are read")
    return raw[:, 1:].copy()


def _palette_chunk(palette: np.ndarray) -> bytes:
    pal = np.asarray(palette)
    if pal.shape != (256, 3) or pal.dtype != np.uint8:
        raise ParameterError(f"palette dtype={pal.dtype}, shape={pal.shape!r}: must be uint8 [256, 3]")
    return _chunk(b"PLTE", pal.tobytes())


def with_palette(png: bytes, palette: np.ndarray) -> bytes:
    """The grey PNG ``png`` (8-bit, as :func:`gray_png` writes) coloured by ``palette``
    (``uint8 [256, 3]``: the colour of each grey level), its image data untouched."""
    h, w, _ = _header(png)
    body = b"".join(_chunk(k, d) for k, d in _chunks(png) if k not in (b"IHDR", b"IEND", b"PLTE"))
    return _SIGNATURE + _ihdr(h, w, _PALETTE) + _palette_chunk(palette) + body + _chunk(b"IEND", b"")


def palette_png(pixels: np.ndarray, palette: np.ndarray, *, level: int = 6) -> bytes:
    """A palette PNG of ``pixels`` (``uint8 [h, w]``, each a palette index)."""
    return with_palette(gray_png(pixels, level=level), palette)
