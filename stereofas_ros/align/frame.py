"""One capture registered to the RGB camera: what d2c_aligner publishes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereofas_ros.align.d2c import Alignment, DepthToColor
from stereofas_ros.align.images import make_rgbi
from stereofas_ros.errors import ImageFormatError


@dataclass(frozen=True, eq=False)
class AlignedFrame:
    """One capture registered to the RGB camera: aligned depth (uint16 mm), IR, RGBI."""

    alignment: Alignment
    depth_mm: np.ndarray
    ir: np.ndarray
    rgbi: np.ndarray


def align_frame(aligner: DepthToColor, depth_mm: np.ndarray, ir: np.ndarray, rgb: np.ndarray,
                ir_bits: int = 10) -> AlignedFrame:
    """What d2c_aligner publishes for a capture (and ``stereofas process`` writes).

    depth_mm: (H, W) uint16 in the IR frame; ir: (H, W) uint8 / uint16 (``ir_bits``
    significant bits); rgb: (Hc, Wc, 3) uint8 RGB. Raises ImageFormatError on sizes that do
    not fit the aligner's cameras.
    """
    if ir.shape != depth_mm.shape:
        raise ImageFormatError(f'expected the IR image at the depth size {depth_mm.shape},'
                               f' got {ir.shape}')
    if rgb.shape[:2] != aligner.rgb_shape:
        raise ImageFormatError(f'expected the RGB image at its camera_info size'
                               f' {aligner.rgb_shape[1]}x{aligner.rgb_shape[0]}, got'
                               f' {rgb.shape[1]}x{rgb.shape[0]}')
    al = aligner.align(depth_mm)
    ir_al = al.image(ir)
    rgbi = make_rgbi(rgb, ir_al, 8 if ir_al.dtype == np.uint8 else ir_bits)
    return AlignedFrame(al, al.depth_mm, ir_al, rgbi)
