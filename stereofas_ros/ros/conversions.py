"""The one module that converts ROS messages to and from numpy arrays and core types.

Images: a received ``sensor_msgs/Image`` becomes a numpy *view* of ``msg.data`` (no copy,
cv_bridge is not used); an outgoing one costs a single copy into ``msg.data``. Stamps are
``builtin_interfaces/Time`` or integer nanoseconds. CameraInfo <-> :class:`CameraModel` and
TransformStamped <-> :class:`Extrinsics` are validated on the way in.
"""

from __future__ import annotations

import array
import operator
import sys
from collections.abc import Collection

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import CameraInfo, Image, PointCloud2, PointField

from stereofas_ros.camera import (
    CameraModel,
    Extrinsics,
    camera_model_from_info,
    extrinsics_from_transform,
    matrix_from_quaternion,
    quaternion_from_matrix,
)
from stereofas_ros.contract import MAX_IMAGE_SIZE
from stereofas_ros.errors import ImageFormatError
from stereofas_ros.pipeline import ENCODINGS, PixelFormat, image_array, image_shape, pixel_format

__all__ = [
    'ENCODINGS', 'HOST_IS_BIGENDIAN', 'NS_PER_S', 'PixelFormat', 'camera_info_from_model',
    'extrinsics_from_transform', 'image_to_numpy', 'matrix_from_quaternion',
    'model_from_camera_info', 'ns_to_stamp',
    'numpy_to_image', 'point_cloud_to_msg', 'stamp_to_ns', 'transform_from_extrinsics',
]

NS_PER_S = 1_000_000_000
HOST_IS_BIGENDIAN = sys.byteorder == 'big'


# ----------------------------------------------------------------------------------- stamps

def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds (since the epoch or any clock's zero) to a ``Time`` message."""
    ns = operator.index(ns)
    sec, nanosec = divmod(ns, NS_PER_S)
    if not -(2**31) <= sec < 2**31:
        raise ValueError(f'expected a stamp within the int32 seconds range, got {ns} ns')
    return Time(sec=sec, nanosec=nanosec)


def stamp_to_ns(stamp: Time) -> int:
    """A ``Time`` message (anything with ``sec`` and ``nanosec``) to integer nanoseconds."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def _to_stamp(stamp: Time | int | None) -> Time:
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return stamp
    return ns_to_stamp(stamp)


# ----------------------------------------------------------------------------------- images

def image_to_numpy(msg: Image, expected_encodings: Collection[str] | None = None) -> np.ndarray:
    """A view of an Image's pixels, without copying (see ``pipeline.image_array``)."""
    return image_array(msg, expected_encodings)


def numpy_to_image(
    arr: np.ndarray, encoding: str, *, stamp: Time | int | None = None, frame_id: str = ''
) -> Image:
    """An Image message holding a copy of ``arr``.

    arr: (H, W) for one-channel encodings, (H, W, C) otherwise, with the encoding's dtype (see
    :func:`image_to_numpy`; e.g. rgb8 (H, W, 3) uint8, 16UC1 (H, W) uint16 millimetres, 32FC1
    (H, W) float32). The data is written unpadded in host byte order. stamp: a ``Time`` or
    integer nanoseconds (None: zero). Raises :class:`ImageFormatError` on a dtype or shape that
    does not fit the encoding.
    """
    fmt = pixel_format(encoding)
    arr = np.asarray(arr)
    if arr.dtype.newbyteorder('=') != fmt.dtype:
        raise ImageFormatError(f'expected dtype {fmt.dtype} for {encoding}, got {arr.dtype}')
    want = 'H, W' if fmt.channels == 1 else f'H, W, {fmt.channels}'
    if arr.ndim < 2 or arr.shape != image_shape(fmt, *arr.shape[:2]):
        raise ImageFormatError(f'expected shape ({want}) for {encoding}, got {arr.shape}')
    height, width = arr.shape[:2]
    if height == 0 or width == 0:
        raise ImageFormatError(f'expected a positive image size, got {width}x{height}')
    arr = np.ascontiguousarray(arr, dtype=fmt.dtype)
    data = array.array('B')
    # One copy; assigning an array.array also skips rclpy's per-byte field check.
    data.frombytes(arr.data.cast('B'))
    msg = Image()
    msg.header.stamp = _to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height, msg.width = height, width
    msg.encoding = encoding
    msg.is_bigendian = HOST_IS_BIGENDIAN
    msg.step = width * fmt.bytes_per_pixel
    msg.data = data
    return msg


# ------------------------------------------------------------------------------ camera info

def camera_info_from_model(
    model: CameraModel, *, stamp: Time | int | None = None, frame_id: str = ''
) -> CameraInfo:
    """A CameraInfo with the model's K, D, R, P (row-major), size and distortion model.

    Binning is 0 and the ROI is zero (the full image), as for an unbinned camera.
    """
    msg = CameraInfo()
    msg.header.stamp = _to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.width, msg.height = model.width, model.height
    msg.distortion_model = model.distortion.model.value
    msg.d = [float(c) for c in model.distortion.coeffs]
    msg.k = model.K.ravel()
    msg.r = model.R.ravel()
    msg.p = model.P.ravel()
    return msg


def model_from_camera_info(msg: CameraInfo, name: str = 'camera',
                           max_size: int = MAX_IMAGE_SIZE) -> CameraModel:
    """A validated :class:`CameraModel` from a CameraInfo (see ``camera_model_from_info``)."""
    return camera_model_from_info(msg, name, max_size)


def transform_from_extrinsics(
    ext: Extrinsics, *, stamp: Time | int | None = None
) -> TransformStamped:
    """``X_parent = R X_child + t`` as a TransformStamped (parent -> header.frame_id, metres)."""
    msg = TransformStamped()
    msg.header.stamp = _to_stamp(stamp)
    msg.header.frame_id = ext.parent
    msg.child_frame_id = ext.child
    tr = msg.transform.translation
    tr.x, tr.y, tr.z = (float(v) for v in ext.t)
    rot = msg.transform.rotation
    rot.x, rot.y, rot.z, rot.w = (float(v) for v in quaternion_from_matrix(ext.R))
    return msg


# ------------------------------------------------------------------------------ point cloud

def point_cloud_to_msg(cloud: np.ndarray, fields: Collection, *, stamp: Time | int | None = None,
                       frame_id: str = '') -> PointCloud2:
    """An organised (H, W) structured array (e.g. ``d2c.pack_point_cloud``) as PointCloud2.

    fields: specs with name, offset, datatype, count (``d2c.POINT_FIELDS``); one tobytes copy.
    """
    if cloud.ndim != 2 or cloud.dtype.fields is None:
        raise ImageFormatError(f'expected an (H, W) structured array, got {cloud.dtype} '
                               f'{cloud.shape}')
    msg = PointCloud2()
    msg.header.stamp = _to_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(cloud.shape[0]), int(cloud.shape[1])
    msg.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
                  for f in fields]
    msg.is_bigendian = HOST_IS_BIGENDIAN
    msg.point_step = int(cloud.dtype.itemsize)
    msg.row_step = msg.point_step * msg.width
    msg.is_dense = False
    data = array.array('B')
    data.frombytes(np.ascontiguousarray(cloud).view(np.uint8).reshape(-1).data)
    msg.data = data
    return msg
