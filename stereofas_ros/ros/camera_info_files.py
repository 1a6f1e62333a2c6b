"""The driver's calibration files, kept as camera_info_manager keeps them: where a stream's
file is (``camera_info_url``, else ``$ROS_HOME/camera_info/<camera>_<stream>.yaml``), the
calibration a stream starts with, and what ``set_camera_info`` accepts and stores."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from stereofas_ros.camera import IDENTITY9, CameraModel, load_camera_model
from stereofas_ros.errors import CalibrationError
from stereofas_ros.ros.conversions import model_from_camera_info

ROTATION_TOL = 1e-3  # R R^T = I and det R = 1 to this (a calibration's printed precision)


def info_path(url: str, camera_name: str, stream: str) -> Path:
    """The file of ``url`` (``file://...`` or a path, ``~`` expanded); an empty url:
    camera_info_manager's default location, ``$ROS_HOME/camera_info/<name>_<stream>.yaml``."""
    if url:
        return Path(url[len('file://'):] if url.startswith('file://') else url).expanduser()
    ros_home = Path(os.environ.get('ROS_HOME', Path.home() / '.ros'))
    return ros_home / 'camera_info' / f'{camera_name}_{stream}.yaml'


def starting_model(path: Path, rig_model: CameraModel, stream: str, size: tuple[int, int],
                   logger: Any) -> CameraModel:
    """The calibration ``stream``, of ``size`` (w, h), starts with: its file when there is one
    that loads (else the rig's, the error logged), scaled to the stream's size (logged)."""
    model = rig_model
    if path.is_file():
        try:
            model = load_camera_model(path)
        except CalibrationError as exc:
            logger.error(f'{exc}; using the rig calibration instead')
    if (model.width, model.height) != size:
        logger.warning(f'{stream} calibration is for {model.width}x{model.height}, the stream'
                       f' is {size[0]}x{size[1]}: scaling it')
        model = model.scaled(*size)
    return model


def accepted_model(info: Any, name: str, stream: str, size: tuple[int, int]) -> CameraModel:
    """What ``<stream>/set_camera_info`` stores for ``info`` (a CameraInfo): the model it
    holds, validated, with an all-zero R (not given) as the identity, for the stream's
    ``size`` (w, h). StereofasError (CalibrationError) otherwise: an R that is not a
    rotation, another size."""
    model = _with_rotation(model_from_camera_info(info, name=name))
    w, h = size
    if (model.width, model.height) != (w, h):
        raise CalibrationError(f'expected a {stream} calibration for {w}x{h}, got'
                               f' {model.width}x{model.height}')
    return model


def _with_rotation(model: CameraModel) -> CameraModel:
    """An all-zero R (not given) as the identity; any other R must be a rotation."""
    R = model.R
    if not np.any(R):
        return replace(model, rectification=IDENTITY9)
    if (np.abs(R @ R.T - np.eye(3)).max() > ROTATION_TOL
            or abs(np.linalg.det(R) - 1.0) > ROTATION_TOL):
        raise CalibrationError(f'expected R (rectification) to be a rotation or all zeros,'
                               f' got {[round(float(v), 6) for v in R.ravel()]}')
    return model
