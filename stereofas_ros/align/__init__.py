"""Depth-to-colour alignment (D2C, the paper's equation 11), the RGB+IR image, point clouds.

Modules: d2c (DepthToColor, Alignment, D2COptions), projection (the rays it precomputes),
kernels (its per-pixel loops, compiled by numba), holes (upsampling-hole footprints,
small-hole fill), images
(register_image, make_rgbi), cloud (point_cloud, pack_point_cloud), frame (align_frame,
AlignedFrame).
"""

from stereofas_ros.align.cloud import (
    CLOUD_DTYPE,
    POINT_FIELDS,
    POINT_STEP,
    PointFieldSpec,
    pack_point_cloud,
    pack_rgb,
    point_cloud,
)
from stereofas_ros.align.d2c import Alignment, D2COptions, DepthToColor
from stereofas_ros.align.frame import AlignedFrame, align_frame
from stereofas_ros.align.images import make_rgbi, register_image

__all__ = [
    'AlignedFrame',
    'Alignment',
    'CLOUD_DTYPE',
    'D2COptions',
    'DepthToColor',
    'POINT_FIELDS',
    'POINT_STEP',
    'PointFieldSpec',
    'align_frame',
    'make_rgbi',
    'pack_point_cloud',
    'pack_rgb',
    'point_cloud',
    'register_image',
]
