"""Board kinds, a detector's answer (:class:`Detection`) and the grey conversions
the detectors share."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import cv2
import numpy as np

from stereofas_ros.errors import ImageFormatError


class BoardKind(enum.Enum):
    """Board types by their CLI name (``stereofas calibrate --board``)."""

    CIRCLES = 'circles'
    ACIRCLES = 'acircles'
    CHESSBOARD = 'chessboard'
    CHARUCO = 'charuco'


@dataclass(frozen=True, eq=False)
class Detection:
    """A detector's answer for one image.

    ok: the board was found. points: (N, 2) float32 pixels, ordered as ``object_points``
    (N, 3) float32 metres (the board points seen, z = 0). ids: (N,) int32 indices of those
    points in ``board.object_points()`` (always set when ok; for full-grid boards it is
    ``arange(N)``). reason: why not, when not ok ('board not found', 'partial: ...').
    method: the detector whose answer was kept (``boards.candidates``: 'blobs', 'opencv',
    'classic', 'sb', ...).
    """

    ok: bool
    points: np.ndarray | None = None
    object_points: np.ndarray | None = None
    ids: np.ndarray | None = None
    reason: str = ''
    image_size: tuple[int, int] | None = None  # (width, height) of the image searched
    method: str = ''

    @classmethod
    def failed(cls, reason: str, image_size: tuple[int, int] | None = None) -> Detection:
        """A not-ok detection with its ``reason``."""
        return cls(False, None, None, None, reason, image_size)

    def __len__(self) -> int:
        return 0 if self.points is None else len(self.points)


def to_gray_float(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 in [0, 1] from a grey / RGB uint8, uint16 or float image.

    uint16 (dim 960 nm IR, any bit depth) is stretched between its 0.1 and 99.9 percentiles;
    3-channel images are taken as RGB (the weights differ from BGR's by little).
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)
        img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    if img.ndim != 2:
        raise ImageFormatError(f'expected a grey (H, W) or RGB (H, W, 3) image, got {img.shape}')
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16 or np.issubdtype(img.dtype, np.integer):
        f = img.astype(np.float32)
        lo, hi = np.percentile(f, (0.1, 99.9))
        if hi <= lo:
            return np.zeros(img.shape, np.float32)
        return np.clip((f - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)
    if np.issubdtype(img.dtype, np.floating):
        return np.clip(np.nan_to_num(img.astype(np.float32)), 0.0, 1.0)
    raise ImageFormatError(f'expected a uint8, uint16 or float image, got {img.dtype}')


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey for OpenCV's detectors (see :func:`to_gray_float`)."""
    img = np.asarray(image)
    if img.dtype == np.uint8 and img.ndim == 2:
        return img
    if img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] in (3, 4):
        return cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    return np.round(to_gray_float(img) * 255.0).astype(np.uint8)
