"""A CameraModel from anything shaped like sensor_msgs/CameraInfo: an rclpy message or a
rosbags one (the one decoder of camera_info, for the nodes and the offline tools alike)."""

from __future__ import annotations

from typing import Any

import numpy as np

from stereofas_ros.camera.model import (
    IDENTITY9,
    CameraModel,
    Distortion,
    Intrinsics,
    check_image_size,
)
from stereofas_ros.contract import MAX_IMAGE_SIZE
from stereofas_ros.errors import CalibrationError

MAX_DISTORTION_COEFFS = 14  # OpenCV's longest model


def camera_model_from_info(msg: Any, name: str = 'camera',
                           max_size: int = MAX_IMAGE_SIZE) -> CameraModel:
    """A validated CameraModel from anything shaped like sensor_msgs/CameraInfo (an rclpy or
    a rosbags message: width, height, k, d, r, p, distortion_model).

    An empty D means no distortion (an empty distortion_model then means plumb_bob); an
    all-zero P means ``[K | 0]``. Raises :class:`CalibrationError` on a zero size, a K that is
    zero, non-finite or not of the form [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], an unknown
    distortion model or a D of the wrong length, a size over ``max_size`` x ``max_size`` or
    arrays of the wrong length (all checked before anything is allocated).
    """
    try:
        check_image_size(int(msg.width), int(msg.height), max_size)
    except CalibrationError as exc:
        raise CalibrationError(f'{name} camera_info: {exc}') from None
    lengths = {'K': (len(msg.k), (9,)), 'R': (len(msg.r), (0, 9)), 'P': (len(msg.p), (0, 12))}
    for key, (n, allowed) in lengths.items():
        if n not in allowed:
            raise CalibrationError(f'expected {" or ".join(map(str, allowed))} values in {key}'
                                   f' of {name}, got {n}')
    if len(msg.d) > MAX_DISTORTION_COEFFS:
        raise CalibrationError(f'expected at most {MAX_DISTORTION_COEFFS} values in D of {name},'
                               f' got {len(msg.d)}')
    k = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    d = [float(x) for x in msg.d]
    dist_model = msg.distortion_model if msg.distortion_model or d else 'plumb_bob'
    p = np.asarray(msg.p, dtype=np.float64)
    model = CameraModel(
        intrinsics=Intrinsics.from_K(k, int(msg.width), int(msg.height)),
        distortion=Distortion.create(dist_model, d),
        name=name,
        rectification=tuple(float(x) for x in msg.r) if len(msg.r) else IDENTITY9,
        projection=None if not np.any(p) else tuple(float(x) for x in p),
    )
    model.validate(max_size)
    return model
