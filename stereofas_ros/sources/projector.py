"""The synthetic speckle projector as the IR camera sees it.

The projector sits at ``b`` along the IR camera's +x axis and shares its intrinsics (a
rectified projector). A dot that lies at column ``u_ref`` in the reference image (a wall at
z0) appears at ``u = u_ref + d`` on a surface at depth z, with ``d = f * b * (1/z - 1/z0)``.
The speckle pattern on a surface is therefore the reference pattern sampled at
``(u - d(u, v), v)`` (bicubic): the DESIGN.md relation exactly, so warping the reference by
the ground-truth disparity reproduces the speckle image's pattern.
"""

from __future__ import annotations

import cv2
import numpy as np

from stereofas_ros.camera import Rig


class SpeckleProjector:
    """The dot pattern on a wall at z0 and on any surface, per IR pixel.

    pattern: (H, W) float32 dot pattern at the IR resolution (see ``load_pattern``);
    blur_px: the sub-surface blur of the presentation's material (0: sharp dots), which
    gives :attr:`material_pattern`.
    """

    def __init__(self, rig: Rig, pattern: np.ndarray, blur_px: float) -> None:
        ir = rig.ir
        self.pattern = pattern
        self.material_pattern = (cv2.GaussianBlur(pattern, (0, 0), blur_px) if blur_px > 0
                                 else pattern)
        self.fb = ir.intrinsics.fx * rig.projector.baseline_m
        self.z0_m = rig.projector.z0_m
        self._cols = np.arange(ir.width, dtype=np.float32)[None, :]
        self._rows = np.broadcast_to(np.arange(ir.height, dtype=np.float32)[:, None],
                                     (ir.height, ir.width)).copy()

    def disparity(self, z: np.ndarray) -> np.ndarray:
        """Speckle disparity (px, float32) of IR pixels at depth z: fb (1/z - 1/z0)."""
        return np.float32(self.fb) / z - np.float32(self.fb / self.z0_m)

    def pattern_at(self, z: np.ndarray, rows: slice = slice(None), cols: slice = slice(None),
                   mask: np.ndarray | None = None) -> np.ndarray:
        """The reference pattern displaced by d = fb (1/z - 1/z0), for pixels [rows, cols]
        at depths z (float32, m): sharp dots, the material's (sub-surface blurred) dots where
        ``mask``."""
        mx = self._cols[:, cols] - self.disparity(z)
        my = self._rows[rows, cols]
        sharp = cv2.remap(self.pattern, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        if mask is None or self.material_pattern is self.pattern:
            return sharp
        blurred = cv2.remap(self.material_pattern, mx, my, cv2.INTER_CUBIC,
                            borderMode=cv2.BORDER_REFLECT)
        return np.where(mask, blurred, sharp)
