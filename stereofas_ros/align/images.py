"""Images of the IR frame registered to the RGB camera through an alignment's mapping, and
the four-channel RGB + IR960 image."""

from __future__ import annotations

import cv2
import numpy as np

from stereofas_ros.errors import ConfigError, ImageFormatError


def register_image(img_ir: np.ndarray, source_index: np.ndarray,
                   ir_shape: tuple[int, int] | None = None, fill: float = 0) -> np.ndarray:
    """Resample an image of the IR frame into the RGB frame through an alignment's mapping.

    img_ir: (H, W) or (H, W, C), any dtype (uint8, uint16, float...). source_index: (Hc, Wc)
    int, IR linear index per RGB pixel, -1 where none. Returns (Hc, Wc[, C]) of img_ir's dtype
    with ``fill`` where the mapping has no source.
    """
    img = np.asarray(img_ir)
    if ir_shape is not None and img.shape[:2] != tuple(ir_shape):
        raise ImageFormatError(
            f'expected an image of the IR frame, shape ({ir_shape[0]}, {ir_shape[1]}[, C]),'
            f' got {img.shape}'
        )
    if img.ndim not in (2, 3):
        raise ImageFormatError(f'expected an (H, W) or (H, W, C) image, got shape {img.shape}')
    n = img.shape[0] * img.shape[1]
    flat = img.reshape(n, -1)
    ext = np.empty((n + 1, flat.shape[1]), img.dtype)
    ext[:n] = flat
    ext[n] = fill  # source -1 picks this row
    out = ext[source_index]
    return out.reshape(source_index.shape + img.shape[2:])


def make_rgbi(rgb: np.ndarray, ir_aligned: np.ndarray, ir_bits: int = 16) -> np.ndarray:
    """The 4-channel unit the FAS models consume: (Hc, Wc, 4) uint8, channels R, G, B, IR960.

    rgb: (Hc, Wc, 3) uint8. ir_aligned: (Hc, Wc) uint8, or uint16 holding ``ir_bits``
    significant bits (16: full range; 10: a 10-bit sensor), scaled to 8 bits by a shift.
    """
    rgb = np.asarray(rgb)
    ir = np.asarray(ir_aligned)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ImageFormatError(f'expected rgb (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}')
    if ir.shape != rgb.shape[:2]:
        raise ImageFormatError(
            f'expected the aligned IR at the RGB size {rgb.shape[:2]}, got {ir.shape}'
        )
    if ir.dtype == np.uint16:
        if not 8 <= ir_bits <= 16:
            raise ConfigError(f'expected ir_bits in [8, 16], got {ir_bits}')
        ir = np.minimum(ir >> (ir_bits - 8), 255).astype(np.uint8)
    elif ir.dtype != np.uint8:
        raise ImageFormatError(f'expected the aligned IR as uint8 or uint16, got {ir.dtype}')
    out = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2RGBA)
    out[..., 3] = ir
    return out
