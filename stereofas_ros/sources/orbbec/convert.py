"""Orbbec frame buffers to the project's images (pure: format names, bytes and sizes).

Colour: RGB, BGR, YUYV, UYVY, MJPG -> (H, W, 3) uint8 RGB. IR: Y8 -> uint8; Y16 (and the
packed-in-16-bit Y10/Y12/Y14 the SDK unpacks) -> uint16 with the project's 10 significant
bits (contract.IR_BITS), whatever bit depth the sensor reports. Depth: Z16 / Y16 times the
frame's depth scale -> uint16 millimetres.
"""

from __future__ import annotations

import cv2
import numpy as np

from stereofas_ros.errors import ImageFormatError
from stereofas_ros.sources.pixels import to_ir_bits

COLOUR_FORMATS = ('RGB', 'BGR', 'YUYV', 'UYVY', 'MJPG')
IR_FORMATS = ('Y8', 'Y16', 'Y10', 'Y12', 'Y14')
DEPTH_FORMATS = ('Z16', 'Y16')


def _plane(data: bytes | np.ndarray, dtype: type, shape: tuple[int, ...],
           what: str) -> np.ndarray:
    buf = np.frombuffer(data, dtype=np.uint8)
    need = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if buf.size < need:
        raise ImageFormatError(f'expected {need} bytes for a {what} frame of {shape}, got'
                               f' {buf.size}')
    return buf[:need].view(dtype).reshape(shape).copy()


def colour_image(fmt: str, data: bytes | np.ndarray, width: int, height: int) -> np.ndarray:
    """An (H, W, 3) uint8 RGB image from a colour frame of format ``fmt``."""
    if fmt == 'RGB':
        return _plane(data, np.uint8, (height, width, 3), fmt)
    if fmt == 'BGR':
        return np.ascontiguousarray(_plane(data, np.uint8, (height, width, 3), fmt)[..., ::-1])
    if fmt in ('YUYV', 'UYVY'):
        code = cv2.COLOR_YUV2RGB_YUYV if fmt == 'YUYV' else cv2.COLOR_YUV2RGB_UYVY
        return cv2.cvtColor(_plane(data, np.uint8, (height, width, 2), fmt), code)
    if fmt == 'MJPG':
        bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None or bgr.shape[:2] != (height, width):
            raise ImageFormatError(f'expected a {width}x{height} JPEG colour frame, got'
                                   f' {"none" if bgr is None else bgr.shape[1::-1]}')
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    raise ImageFormatError(f'expected a colour format in {COLOUR_FORMATS}, got {fmt!r}')


def ir_image(fmt: str, data: bytes | np.ndarray, width: int, height: int,
             bits: int = 0) -> np.ndarray:
    """An IR image: Y8 as (h, w) uint8; 16-bit formats as uint16 with 10 significant bits
    (``bits``: what the frame reports, 0 = what the format says)."""
    if fmt == 'Y8':
        return _plane(data, np.uint8, (height, width), fmt)
    if fmt in IR_FORMATS:
        img = _plane(data, np.uint16, (height, width), fmt)
        return to_ir_bits(img, bits or (16 if fmt == 'Y16' else int(fmt[1:])))
    raise ImageFormatError(f'expected an IR format in {IR_FORMATS}, got {fmt!r}')


def depth_image(fmt: str, data: bytes | np.ndarray, width: int, height: int,
                scale_mm: float = 1.0) -> np.ndarray:
    """(h, w) uint16 millimetres from a depth frame whose unit is ``scale_mm`` mm."""
    if fmt not in DEPTH_FORMATS:
        raise ImageFormatError(f'expected a depth format in {DEPTH_FORMATS}, got {fmt!r}')
    raw = _plane(data, np.uint16, (height, width), fmt)
    if scale_mm == 1.0:
        return raw
    return np.clip(np.rint(raw * float(scale_mm)), 0, 65535).astype(np.uint16)
