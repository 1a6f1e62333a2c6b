"""Quality figures of one aligned frame inside its face box: sharpness, exposure, distance and
depth coverage (the checks a FAS data set filters on)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np

from stereofas_ros.contract import IR_BITS
from stereofas_ros.errors import ImageFormatError
from stereofas_ros.quality.detector import detect_face
from stereofas_ros.quality.face_box import FaceBox

DARK_FRACTION = 0.02  # of full scale: an IR pixel at or below this is dark (underexposed)
NAN = float('nan')

# The flat columns of FrameQuality.to_row(), in order (a manifest's quality columns).
QUALITY_COLUMNS = ('face_found', 'box_x', 'box_y', 'box_w', 'box_h', 'sharpness',
                   'rgb_mean', 'rgb_clipped', 'ir_mean', 'ir_saturated', 'ir_dark',
                   'face_distance_m', 'depth_valid')


@dataclass(frozen=True)
class FrameQuality:
    """Figures of one frame inside its face box (NaN where no box).

    sharpness: variance of the Laplacian of the RGB image's gray levels (0..255) in the box;
    rgb_mean, ir_mean: mean level, fraction of full scale; rgb_clipped: fraction of box
    pixels with a channel at 255; ir_saturated / ir_dark: fraction at full scale / at or
    below ``DARK_FRACTION`` of it; distance_m: median valid aligned depth in the box's
central half (:func:`central_half`, m), the head's distance;
    depth_valid: fraction of box pixels with valid depth.
    """

    box: FaceBox | None
    sharpness: float = NAN
    rgb_mean: float = NAN
    rgb_clipped: float = NAN
    ir_mean: float = NAN
    ir_saturated: float = NAN
    ir_dark: float = NAN
    distance_m: float = NAN
    depth_valid: float = NAN

    @property
    def face_found(self) -> bool:
        return self.box is not None

    def to_row(self) -> dict[str, Any]:
        """The figures as flat columns (``QUALITY_COLUMNS``), the box as box_x .. box_h
        (-1 without a box), ``distance_m`` as ``face_distance_m`` (a manifest's
        ``distance_m`` is the distance the session recorded)."""
        figures = {k: v for k, v in asdict(self).items() if k not in ('box', 'distance_m')}
        figures['face_distance_m'] = self.distance_m
        b = self.box
        box = {'box_x': b.x, 'box_y': b.y, 'box_w': b.w, 'box_h': b.h} if b else \
            dict.fromkeys(('box_x', 'box_y', 'box_w', 'box_h'), -1)
        row = {'face_found': self.face_found, **box, **figures}
        return {k: row[k] for k in QUALITY_COLUMNS}


def ir_full_scale(ir: np.ndarray) -> int:
    """Full scale of an IR image: 255 for 8 bit, the sensor's 10 bits for 16 bit."""
    if ir.dtype == np.uint8:
        return 255
    if ir.dtype == np.uint16:
        return (1 << IR_BITS) - 1
    raise ImageFormatError(f'expected an 8 or 16-bit IR image, got {ir.dtype}')


def sharpness(gray: np.ndarray) -> float:
    """Variance of the Laplacian of ``gray`` (H, W) levels: higher is sharper."""
    lap = cv2.Laplacian(np.ascontiguousarray(gray, dtype=np.float32), cv2.CV_32F, ksize=1)
    return float(lap.astype(np.float64).var())


def central_half(box: FaceBox) -> FaceBox:
    """The box's central half in each direction: on the face whatever the detector's margin
    (the corners of a face box see the background)."""
    w, h = max(1, box.w // 2), max(1, box.h // 2)
    return FaceBox(box.x + (box.w - w) // 2, box.y + (box.h - h) // 2, w, h)


def frame_quality(rgb: np.ndarray, ir: np.ndarray, depth_mm: np.ndarray,
                  box: FaceBox | None = None) -> FrameQuality:
    """The quality of one aligned frame: ``rgb`` (H, W, 3) uint8, ``ir`` (H, W) uint8 or
    uint16 registered to it, ``depth_mm`` (H, W) uint16 mm registered to it (0 = invalid).
    ``box``: the face box (none: :func:`detect_face` on ``rgb``)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ImageFormatError(f'expected an (H, W, 3) uint8 RGB image, got {rgb.shape}'
                               f' {rgb.dtype}')
    for name, img in (('ir', ir), ('depth', depth_mm)):
        if img.shape != rgb.shape[:2]:
            raise ImageFormatError(f'expected the {name} image registered to the RGB one'
                                   f' ({rgb.shape[1]}x{rgb.shape[0]}), got {img.shape}')
    if depth_mm.dtype != np.uint16:
        raise ImageFormatError(f'expected uint16 mm depth, got {depth_mm.dtype}')
    full = ir_full_scale(ir)
    found = detect_face(rgb) if box is None else box
    inside = found.clipped(rgb.shape) if found is not None else None
    if inside is None:
        return FrameQuality(box=None)
    rows, cols = inside.slices()
    c_rgb, c_ir, c_depth = rgb[rows, cols], ir[rows, cols], depth_mm[rows, cols]
    valid = c_depth > 0
    core = central_half(inside).slices()
    core_depth = depth_mm[core][depth_mm[core] > 0]
    gray = cv2.cvtColor(np.ascontiguousarray(c_rgb), cv2.COLOR_RGB2GRAY)
    return FrameQuality(
        box=inside,
        sharpness=sharpness(gray),
        rgb_mean=float(c_rgb.mean()) / 255.0,
        rgb_clipped=float((c_rgb >= 255).any(axis=2).mean()),
        ir_mean=float(c_ir.mean()) / full,
        ir_saturated=float((c_ir >= full).mean()),
        ir_dark=float((c_ir <= DARK_FRACTION * full).mean()),
        distance_m=float(np.median(core_depth)) / 1000.0 if core_depth.size else NAN,
        depth_valid=float(valid.mean()),
    )
