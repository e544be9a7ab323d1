"""A minimal PNG writer (8-bit RGB, no dependencies beyond zlib) and a heatmap colour ramp.

The docs' attention pictures are made on machines without matplotlib or Pillow, so this writes
the format directly: signature, IHDR, one zlib-compressed IDAT with filter byte 0 per row, IEND.
"""

from __future__ import annotations

import pathlib
import struct
import zlib

import numpy as np

# A perceptually ordered ramp (dark blue -> teal -> yellow), interpolated linearly.
_RAMP = np.array([[13, 8, 135], [84, 2, 163], [139, 10, 165], [185, 50, 137], [219, 92, 104],
                  [244, 136, 73], [254, 188, 43], [240, 249, 33]], np.float64)  # fmt: skip


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def write_png(path: pathlib.Path, rgb: np.ndarray) -> None:
    """rgb: uint8 [H, W, 3]."""
    rgb = np.ascontiguousarray(rgb, np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected [H, W, 3] uint8, got {rgb.shape}")
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[y].tobytes() for y in range(h))
    png = b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
    png += _chunk(b"IDAT", zlib.compress(raw, 9)) + _chunk(b"IEND", b"")
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)


def heatmap(values: np.ndarray, vmax: float | None = None, cell: tuple[int, int] = (1, 1)) -> np.ndarray:
    """values [rows, cols] >= 0 -> uint8 RGB, each value a cell of cell=(height, width) pixels."""
    v = np.asarray(values, np.float64)
    top = float(vmax if vmax is not None else v.max()) or 1.0
    x = np.clip(v / top, 0.0, 1.0) * (len(_RAMP) - 1)
    lo = np.floor(x).astype(int).clip(0, len(_RAMP) - 2)
    frac = (x - lo)[..., None]
    rgb = _RAMP[lo] * (1 - frac) + _RAMP[lo + 1] * frac
    rgb = np.repeat(np.repeat(rgb, cell[0], axis=0), cell[1], axis=1)
    return rgb.round().astype(np.uint8)
