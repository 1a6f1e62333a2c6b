"""Depth-to-colour alignment (D2C, the paper's equation 11), the RGB+IR image, point clouds."""

from stereofas_ros.align.d2c import (
    CLOUD_DTYPE,
    POINT_FIELDS,
    POINT_STEP,
    AlignedFrame,
    Alignment,
    D2COptions,
    DepthToColor,
    PointFieldSpec,
    align_frame,
    make_rgbi,
    pack_point_cloud,
    pack_rgb,
    point_cloud,
    register_image,
)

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
