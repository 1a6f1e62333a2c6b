"""A face box in image pixels: where it is, its overlap with another, the box of a mask."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereofas_ros.errors import StereofasError


@dataclass(frozen=True)
class FaceBox:
    """An axis-aligned box: top-left corner ``(x, y)`` and size ``(w, h)``, integer pixels."""

    x: int
    y: int
    w: int
    h: int

    def __post_init__(self) -> None:
        if self.w <= 0 or self.h <= 0:
            raise StereofasError(f'expected a face box of positive size, got {self.w}x{self.h}')

    @property
    def area(self) -> int:
        return self.w * self.h

    def iou(self, other: FaceBox) -> float:
        """Intersection over union with ``other`` (0 = apart, 1 = the same box)."""
        iw = min(self.x + self.w, other.x + other.w) - max(self.x, other.x)
        ih = min(self.y + self.h, other.y + other.h) - max(self.y, other.y)
        inter = max(iw, 0) * max(ih, 0)
        return inter / float(self.area + other.area - inter)

    def clipped(self, shape: tuple[int, ...]) -> FaceBox | None:
        """The part inside an image of ``shape`` (H, W, ...), or None when none is."""
        x0, y0 = max(self.x, 0), max(self.y, 0)
        x1, y1 = min(self.x + self.w, shape[1]), min(self.y + self.h, shape[0])
        if x1 <= x0 or y1 <= y0:
            return None
        return FaceBox(x0, y0, x1 - x0, y1 - y0)

    def square(self, scale: float = 1.0) -> FaceBox:
        """The square of side ``scale`` x the longer side, on the same centre (for crops)."""
        side = max(1, round(max(self.w, self.h) * scale))
        cx, cy = self.x + self.w / 2.0, self.y + self.h / 2.0
        return FaceBox(round(cx - side / 2.0), round(cy - side / 2.0), side, side)

    def slices(self) -> tuple[slice, slice]:
        """Row and column slices of the box (clip it first for an image)."""
        return slice(self.y, self.y + self.h), slice(self.x, self.x + self.w)


def box_from_mask(mask: np.ndarray) -> FaceBox | None:
    """The bounding box of the True pixels of ``mask`` (H, W) bool, or None if none is."""
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        return None
    x0, y0 = int(xs.min()), int(ys.min())
    return FaceBox(x0, y0, int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1)
