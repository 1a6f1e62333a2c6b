"""One rendered capture of the synthetic camera, with its ground truth."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SyntheticFrame:
    """One capture. Images share the capture instant ``time_s`` (s, see
    ``SyntheticConfig.time_s``)."""

    index: int
    time_s: float
    rgb: np.ndarray  # (Hc, Wc, 3) uint8
    ir: np.ndarray  # (H, W) uint8, 960 nm flood
    speckle: np.ndarray  # (H, W) uint8, laser on
    depth_ir: np.ndarray  # (H, W) float32 metres, 0 = no surface
    disparity: np.ndarray  # (H, W) float32 pixels, ground truth
    depth_rgb: np.ndarray  # (Hc, Wc) float32 metres (Z in the RGB frame)
    ir_in_rgb: np.ndarray  # (Hc, Wc) uint8, the flood IR rendered in the RGB frame
    face_mask: np.ndarray  # (H, W) bool, presentation pixels (face / sheet)
    face_mask_rgb: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, bool))

    @property
    def depth_ir_mm(self) -> np.ndarray:
        """(H, W) uint16 millimetres, 0 = invalid (REP 118)."""
        return depth_to_mm(self.depth_ir)

    @property
    def depth_rgb_mm(self) -> np.ndarray:
        """(Hc, Wc) uint16 millimetres, 0 = invalid (REP 118)."""
        return depth_to_mm(self.depth_rgb)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """float metres (0 / NaN = invalid) to uint16 millimetres (0 = invalid, saturating)."""
    d = np.nan_to_num(depth_m, nan=0.0) * 1000.0
    mm: np.ndarray = np.clip(np.rint(d), 0, 65535).astype(np.uint16)
    return mm
