"""Serialized messages without rclpy: rosbags' typestore decodes and encodes the
``sensor_msgs`` messages the nodes publish."""

from __future__ import annotations

import struct
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from stereofas_ros.bag import default_typestore
from stereofas_ros.camera import (
    CameraModel,
)
from stereofas_ros.contract import (
    CAMERA_INFO,
)

HOST_IS_BIGENDIAN = sys.byteorder == 'big'


def decode(raw: bytes, msgtype: str) -> Any:
    return default_typestore().deserialize_cdr(raw, msgtype)


def encode(msg: Any, msgtype: str) -> bytes:
    return bytes(default_typestore().serialize_cdr(msg, msgtype))


def make_header(stamp_ns: int, frame_id: str) -> Any:
    """A std_msgs/Header of the typestore: stamp (ns) and frame."""
    t = default_typestore().types
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
        sec=sec, nanosec=nanosec), frame_id=frame_id)


def _cdr_string(s: str, pos: int) -> tuple[bytes, int]:
    """A CDR string at byte offset ``pos`` (after the encapsulation header): its 4-byte
    alignment padding, length (with the NUL) and bytes; returns it and the new offset."""
    pad = b'\x00' * (-pos % 4)
    b = s.encode('utf-8') + b'\x00'
    return pad + struct.pack('<I', len(b)) + b, pos + len(pad) + 4 + len(b)


def image_message(arr: np.ndarray, encoding: str, header: Any) -> bytes:
    """A serialized (little-endian CDR) sensor_msgs/Image of ``arr`` (host byte order,
    unpadded rows), as ``numpy_to_image`` builds it: the same bytes as the typestore's
    serializer (a test checks), written here directly because that serializer copies the
    pixels several times (7 ms a frame for the seven images of one capture, against 0.6 ms
    this way: the live acquisition serializes every image it publishes)."""
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    step = w * arr.dtype.itemsize * (1 if arr.ndim == 2 else arr.shape[2])
    stamp = header.stamp
    parts: list[bytes | memoryview] = [b'\x00\x01\x00\x00',
                                       struct.pack('<iI', stamp.sec, stamp.nanosec)]
    frame, pos = _cdr_string(header.frame_id, 8)
    parts.append(frame)
    pad = b'\x00' * (-pos % 4)
    parts.append(pad + struct.pack('<II', h, w))
    enc, pos = _cdr_string(encoding, pos + len(pad) + 8)
    parts.append(enc)
    pos += 1  # is_bigendian
    pad2 = b'\x00' * (-pos % 4)
    parts.append(struct.pack('<B', int(HOST_IS_BIGENDIAN)) + pad2
                 + struct.pack('<II', step, arr.nbytes))
    parts.append(arr.data if arr.flags.c_contiguous else arr.tobytes())
    return b''.join(parts)


def camera_info_message(model: CameraModel, header: Any) -> bytes:
    """A serialized CameraInfo of a model, as ``ros.conversions.camera_info_from_model``."""
    t = default_typestore().types
    msg = t[CAMERA_INFO](
        header=header, height=model.height, width=model.width,
        distortion_model=model.distortion.model.value,
        d=np.array([float(c) for c in model.distortion.coeffs], np.float64),
        k=model.K.ravel(), r=model.R.ravel(), p=model.P.ravel(), binning_x=0, binning_y=0,
        roi=t['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))
    return encode(msg, CAMERA_INFO)


def with_header(msg: Any, header: Any, msgtype: str) -> bytes:
    """``msg`` re-serialized with another header (the depth node's ``info.header = ...``)."""
    return encode(replace(msg, header=header), msgtype)
