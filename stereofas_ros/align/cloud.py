"""Organised point clouds of aligned depth in the RGB frame, packed for
sensor_msgs/PointCloud2 (x, y, z, rgb, ir float32)."""

from __future__ import annotations

import sys
from dataclasses import dataclass

import cv2
import numpy as np

from stereofas_ros.camera import CameraModel, Distortion, Intrinsics
from stereofas_ros.errors import ImageFormatError

_LITTLE = sys.byteorder == 'little'


@dataclass(frozen=True)
class PointFieldSpec:
    """One field of a sensor_msgs/PointCloud2 (datatype 7 = PointField.FLOAT32)."""

    name: str
    offset: int
    datatype: int = 7
    count: int = 1


POINT_FIELDS = (PointFieldSpec('x', 0), PointFieldSpec('y', 4), PointFieldSpec('z', 8),
                PointFieldSpec('rgb', 12), PointFieldSpec('ir', 16))
POINT_STEP = 20
CLOUD_DTYPE = np.dtype({'names': [f.name for f in POINT_FIELDS],
                        'formats': [np.float32] * len(POINT_FIELDS),
                        'offsets': [f.offset for f in POINT_FIELDS],
                        'itemsize': POINT_STEP})


def point_cloud(aligned_depth_mm: np.ndarray, rgb_model: CameraModel) -> np.ndarray:
    """Organised point cloud of aligned depth in the RGB frame.

    aligned_depth_mm: (Hc, Wc) uint16 mm, 0 = invalid. Every pixel centre is unprojected with
    the RGB model (undistorted) and its Z. Returns (Hc, Wc, 3) float32 metres, NaN where the
    depth is invalid.
    """
    d = np.asarray(aligned_depth_mm)
    if d.dtype != np.uint16 or d.shape != (rgb_model.height, rgb_model.width):
        raise ImageFormatError(
            f'expected aligned depth uint16 of shape ({rgb_model.height}, {rgb_model.width}),'
            f' got {d.dtype} {d.shape}'
        )
    rays = _rays32(rgb_model)
    z = d.astype(np.float32) * np.float32(0.001)
    z[d == 0] = np.nan
    out = np.empty(d.shape + (3,), np.float32)
    np.multiply(rays[..., 0], z, out=out[..., 0])
    np.multiply(rays[..., 1], z, out=out[..., 1])
    out[..., 2] = z
    return out


_RAYS32: dict[tuple[Intrinsics, Distortion], np.ndarray] = {}


def _rays32(model: CameraModel) -> np.ndarray:
    key = (model.intrinsics, model.distortion)
    rays = _RAYS32.get(key)
    if rays is None:
        if len(_RAYS32) >= 8:
            _RAYS32.clear()
        rays = model.pixel_rays().astype(np.float32)
        _RAYS32[key] = rays
    return rays


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 -> (...) float32 whose bits are ``r << 16 | g << 8 | b`` (PCL / ROS)."""
    rgb = np.asarray(rgb)
    if _LITTLE and rgb.ndim == 3 and rgb.dtype == np.uint8 and rgb.shape[2] == 3:
        r, g, b = cv2.split(np.ascontiguousarray(rgb))  # bytes b, g, r, 0 = the uint32
        return cv2.merge([b, g, r, np.zeros_like(r)]).view(np.float32)[..., 0]
    c = rgb.astype(np.uint32)
    packed = (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
    return packed.view(np.float32)


def pack_point_cloud(points: np.ndarray, rgb: np.ndarray, ir: np.ndarray) -> np.ndarray:
    """Pack an organised cloud for a sensor_msgs/PointCloud2.

    points: (H, W, 3) float32 m (NaN = invalid); rgb: (H, W, 3) uint8; ir: (H, W) uint8,
    uint16 or float. Returns an (H, W) structured array of :data:`CLOUD_DTYPE` (x, y, z, rgb,
    ir float32 at offsets 0, 4, 8, 12, 16; point_step 20, host byte order): the message takes
    ``height=H, width=W, fields=POINT_FIELDS, point_step=20, row_step=20 * W,
    is_dense=False, data=cloud.tobytes()``.
    """
    pts = np.asarray(points)
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise ImageFormatError(f'expected points (H, W, 3), got {pts.shape}')
    hw = pts.shape[:2]
    rgb = np.asarray(rgb)
    ir = np.asarray(ir)
    if rgb.shape != hw + (3,) or rgb.dtype != np.uint8:
        raise ImageFormatError(f'expected rgb {hw + (3,)} uint8, got {rgb.dtype} {rgb.shape}')
    if ir.shape != hw:
        raise ImageFormatError(f'expected ir of shape {hw}, got {ir.shape}')
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    chans = [*cv2.split(pts), pack_rgb(rgb), np.ascontiguousarray(ir, dtype=np.float32)]
    return cv2.merge(chans).view(CLOUD_DTYPE)[..., 0]  # (H, W, 5) float32 = (H, W) records
