"""Image messages as numpy arrays: the one decoder, for rclpy messages (the nodes) and rosbags
messages (the offline tools) alike — anything with ``height``, ``width``, ``encoding``,
``is_bigendian``, ``step`` and ``data``.

A received image becomes a *view* of its data (no copy, no cv_bridge); only a byte order other
than the host's costs a copy.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any, NamedTuple

import cv2
import numpy as np

from stereofas_ros.camera import check_image_size
from stereofas_ros.contract import MAX_IMAGE_SIZE
from stereofas_ros.errors import ImageFormatError


class PixelFormat(NamedTuple):
    """Storage of one encoding: element dtype (native order) and channels per pixel."""

    dtype: np.dtype
    channels: int

    @property
    def bytes_per_pixel(self) -> int:
        return self.dtype.itemsize * self.channels


_U8, _U16, _F32 = np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32)

#: Supported ``sensor_msgs/Image`` encodings (REP 118 / sensor_msgs image_encodings names).
ENCODINGS: dict[str, PixelFormat] = {
    'rgb8': PixelFormat(_U8, 3),
    'bgr8': PixelFormat(_U8, 3),
    'rgba8': PixelFormat(_U8, 4),
    'bgra8': PixelFormat(_U8, 4),
    '8UC4': PixelFormat(_U8, 4),
    'mono8': PixelFormat(_U8, 1),
    '8UC1': PixelFormat(_U8, 1),
    'mono16': PixelFormat(_U16, 1),
    '16UC1': PixelFormat(_U16, 1),
    '32FC1': PixelFormat(_F32, 1),
}


def pixel_format(encoding: str) -> PixelFormat:
    """The storage of ``encoding``; ImageFormatError for an unsupported one."""
    try:
        return ENCODINGS[encoding]
    except KeyError:
        raise ImageFormatError(
            f'expected an encoding in {sorted(ENCODINGS)}, got {encoding!r}'
        ) from None


def image_shape(fmt: PixelFormat, height: int, width: int) -> tuple[int, ...]:
    """(H, W) for one channel, (H, W, C) otherwise."""
    return (height, width) if fmt.channels == 1 else (height, width, fmt.channels)


def image_array(msg: Any, encodings: Collection[str] | None = None,
                what: str | None = None, max_size: int = MAX_IMAGE_SIZE) -> np.ndarray:
    """A view of an Image message's pixels, without copying.

    Returns (H, W) for one-channel encodings and (H, W, C) otherwise, with the encoding's
    dtype: uint8 (rgb8, bgr8, rgba8, bgra8, 8UC4, mono8, 8UC1), uint16 (mono16, 16UC1), float32
    (32FC1). Channel order is the encoding's (no conversion). Row padding (step > W * bytes per
    pixel) is skipped with strides. The view shares ``msg.data`` (writeable when that is an
    ``array.array``, read-only for ``bytes``); only when the message's byte order differs from
    the host's is a byte-swapped native copy returned. ``encodings``: the accepted ones (None:
    any supported); ``what`` prefixes the error (e.g. the topic). Raises ImageFormatError,
    also for a size over ``max_size`` x ``max_size`` or a step or data length that does not
    fit the size (checked before anything is allocated).
    """
    try:
        return _image_array(msg, encodings, max_size)
    except ImageFormatError as exc:
        if what:
            raise ImageFormatError(f'{what}: {exc}') from None
        raise


def _image_array(msg: Any, encodings: Collection[str] | None, max_size: int) -> np.ndarray:
    if encodings is not None and msg.encoding not in encodings:
        raise ImageFormatError(
            f'expected an encoding in {sorted(encodings)}, got {msg.encoding!r}'
        )
    fmt = pixel_format(msg.encoding)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    check_image_size(width, height, max_size, ImageFormatError)
    row_bytes = width * fmt.bytes_per_pixel
    if step < row_bytes:
        raise ImageFormatError(
            f'expected step >= {row_bytes} ({width} px * {fmt.bytes_per_pixel} B) for'
            f' {msg.encoding}, got {step}'
        )
    raw = np.frombuffer(msg.data, dtype=np.uint8) if not isinstance(msg.data, np.ndarray) \
        else msg.data.view(np.uint8).reshape(-1)
    if raw.size != step * height:
        raise ImageFormatError(
            f'expected {step * height} bytes of data (step {step} * height {height}), got'
            f' {raw.size}'
        )
    dtype = fmt.dtype.newbyteorder('>' if msg.is_bigendian else '<')
    rows = raw.reshape(height, step)
    if step != row_bytes:
        rows = rows[:, :row_bytes]
    img = rows.view(dtype).reshape(image_shape(fmt, height, width))
    if dtype.isnative:
        return img
    return img.astype(fmt.dtype)


def rgb8(image: np.ndarray, encoding: str) -> np.ndarray:
    """An rgb8 or bgr8 image as (H, W, 3) RGB (a copy only for bgr8)."""
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if encoding == 'bgr8' else image


def ir_pixels(img: np.ndarray, encoding: str) -> np.ndarray:
    """An IR frame in the published encoding: mono16 carries the module's 10-bit sensor
    values (an 8-bit frame is shifted up by 2), mono8 8 bits (a 10-bit frame shifted down)."""
    if encoding == 'mono16':
        return img.astype(np.uint16) << 2 if img.dtype == np.uint8 else img
    return img if img.dtype == np.uint8 else (img >> 2).clip(0, 255).astype(np.uint8)
