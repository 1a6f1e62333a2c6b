"""Pixel conversions every device source shares: IR frames to the contract's 10 bits, and
the grey (luma) plane of a YUYV frame."""

from __future__ import annotations

import numpy as np

from stereofas_ros.contract import IR_BITS
from stereofas_ros.errors import ImageFormatError


def to_ir_bits(img: np.ndarray, bits: int) -> np.ndarray:
    """A uint16 image with ``bits`` significant bits as one with IR_BITS (10)."""
    if bits <= 0 or bits > 16:
        raise ImageFormatError(f'expected 1..16 significant bits, got {bits}')
    if bits > IR_BITS:
        return (img >> (bits - IR_BITS)).astype(np.uint16)
    return (img.astype(np.uint16) << (IR_BITS - bits)).astype(np.uint16)


def yuyv_grey(buf: np.ndarray, width: int, height: int) -> np.ndarray:
    """The Y plane of a packed YUYV (or a (h, w, 2)) frame: an IR sensor sent as YUYV."""
    flat = np.ascontiguousarray(buf).reshape(-1)
    if flat.dtype != np.uint8 or flat.size != width * height * 2:
        raise ImageFormatError(f'expected a {width}x{height} YUYV frame of'
                               f' {width * height * 2} bytes, got {flat.size} {flat.dtype}')
    return flat.reshape(height, width, 2)[..., 0].copy()
