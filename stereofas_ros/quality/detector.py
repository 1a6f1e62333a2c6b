"""The face detector: OpenCV's LBP frontal-face cascade as scikit-image ships it.

OpenCV 5 (the pinned opencv-python-headless) no longer has ``CascadeClassifier`` nor the
``cv2.data`` cascade files, and its DNN detector (YuNet) needs a model file that no package
ships. scikit-image ships OpenCV's ``lbpcascade_frontalface`` in its wheel and runs it
(``skimage.feature.Cascade``): nothing is downloaded at run time.
"""

from __future__ import annotations

import functools
from typing import Any

import cv2
import numpy as np

from stereofas_ros.errors import ImageFormatError
from stereofas_ros.quality.face_box import FaceBox

# Searched at 256 px wide, scales 1.15 apart, windows moved by 1.5 px (x window / 24): ~90 ms
# for a 640x480 frame here, 4-6x faster than 320 px and step 1, the same boxes on the
# astronaut and the synthetic faces (IoU >= 0.6 against their truth at 0.35 to 1.0 m).
DETECT_WIDTH = 256  # px: images are searched at this width (faces >= MIN_FACE_PX here)
MIN_FACE_PX = 24  # px at DETECT_WIDTH: the cascade's window (a 60 px face at 640 px wide)
SCALE_FACTOR = 1.15  # between search scales
STEP_RATIO = 1.5  # window step, in units of the window's scale


@functools.lru_cache(maxsize=1)
def _cascade() -> Any:
    from skimage.data import lbp_frontal_face_cascade_filename
    from skimage.feature import Cascade

    return Cascade(lbp_frontal_face_cascade_filename())  # type: ignore[no-untyped-call]


def _gray(rgb: np.ndarray) -> np.ndarray:
    if rgb.ndim == 2:
        return rgb
    if rgb.ndim == 3 and rgb.shape[2] in (3, 4):
        return cv2.cvtColor(np.ascontiguousarray(rgb[..., :3]), cv2.COLOR_RGB2GRAY)
    raise ImageFormatError(f'expected an (H, W, 3) RGB or (H, W) gray image, got {rgb.shape}')


def detect_faces(rgb: np.ndarray) -> list[FaceBox]:
    """Every frontal face in ``rgb`` ((H, W, 3) uint8 RGB, or gray), largest first, in the
    image's pixels. The image is searched at ``DETECT_WIDTH`` columns (smaller ones as they
    are)."""
    gray = _gray(rgb)
    if gray.dtype != np.uint8:
        raise ImageFormatError(f'expected a uint8 image, got {gray.dtype}')
    scale = min(1.0, DETECT_WIDTH / gray.shape[1])
    small = gray if scale == 1.0 else cv2.resize(gray, None, fx=scale, fy=scale,
                                                 interpolation=cv2.INTER_AREA)
    side = min(small.shape[:2])
    if side < MIN_FACE_PX:
        return []
    found = _cascade().detect_multi_scale(
        img=small, scale_factor=SCALE_FACTOR, step_ratio=STEP_RATIO, min_size=(MIN_FACE_PX,) * 2,
        max_size=(side, side))
    boxes = [FaceBox(round(d['c'] / scale), round(d['r'] / scale),
                     max(1, round(d['width'] / scale)), max(1, round(d['height'] / scale)))
             for d in found]
    return sorted(boxes, key=lambda b: (-b.area, b.y, b.x))


def detect_face(rgb: np.ndarray) -> FaceBox | None:
    """The largest frontal face in ``rgb``, or None."""
    faces = detect_faces(rgb)
    return faces[0] if faces else None
