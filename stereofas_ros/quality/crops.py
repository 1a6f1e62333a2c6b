"""Fixed-size face crops of aligned images (CASIA-SURF style: the same box in RGB, IR and
depth, resized to one square size)."""

from __future__ import annotations

import cv2
import numpy as np

from stereofas_ros.errors import StereofasError
from stereofas_ros.quality.face_box import FaceBox

CROP_SIZE = 112  # px, side of a crop
CROP_SCALE = 1.2  # the crop's side over the face box's longer side


def crop_box(box: FaceBox, scale: float = CROP_SCALE) -> FaceBox:
    """The square region cropped around a face box (may reach outside the image)."""
    return box.square(scale)


def crop_face(img: np.ndarray, box: FaceBox, size: int = CROP_SIZE, nearest: bool = False,
              scale: float = CROP_SCALE) -> np.ndarray:
    """The square ``crop_box(box, scale)`` of ``img`` ((H, W) or (H, W, C), any dtype),
    zero outside the image, resized to ``size`` x ``size``. ``nearest``: nearest-neighbour
    resampling (depth: no blend of valid and invalid pixels), else area averaging."""
    if size < 1:
        raise StereofasError(f'expected a crop size >= 1, got {size}')
    sq = crop_box(box, scale)
    h, w = img.shape[:2]
    pad = (max(0, -sq.y), max(0, sq.y + sq.h - h), max(0, -sq.x), max(0, sq.x + sq.w - w))
    inside = sq.clipped(img.shape)
    if inside is None:
        out = np.zeros((size, size, *img.shape[2:]), img.dtype)
        return out
    rows, cols = inside.slices()
    region = cv2.copyMakeBorder(np.ascontiguousarray(img[rows, cols]), *pad,
                                cv2.BORDER_CONSTANT, value=0)
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
    out = cv2.resize(region, (size, size), interpolation=interp)
    return out.reshape(size, size, *img.shape[2:])
