"""Calibration files: camera YAML (ROS camera_calibration_parsers format) and extrinsics
YAML.

Writes are atomic (temporary file + rename) and keep the previous file as ``<name>.bak``, so a
crash or a bad calibration never leaves a half-written or lost file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.camera.extrinsics import Extrinsics
from stereofas_ros.camera.model import IDENTITY9, CameraModel, Distortion, Intrinsics
from stereofas_ros.contract import IR_FRAME, RGB_FRAME
from stereofas_ros.errors import CalibrationError
from stereofas_ros.files import atomic_write_text, read_text_file, yaml_problem


def load_yaml(path: str | os.PathLike[str]) -> dict[str, Any]:
    p = Path(path)
    text = read_text_file(p, 'calibration', error=CalibrationError)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f'expected valid YAML in {p}, got: {yaml_problem(exc)}'
                               ) from None
    if not isinstance(data, dict):
        raise CalibrationError(f'expected a YAML mapping in {p}, got {type(data).__name__}')
    return data


def _matrix(data: dict[str, Any], key: str, rows: int, cols: int | None) -> list[float]:
    """Read a ``{rows, cols, data}`` matrix; cols=None accepts any length (distortion)."""
    m = data.get(key)
    if not isinstance(m, dict) or 'data' not in m:
        raise CalibrationError(f'expected {key}: {{rows, cols, data}}, got {m!r}')
    vals = _numbers(m['data'] or [], key)
    if cols is not None and len(vals) != rows * cols:
        raise CalibrationError(f'expected {rows * cols} values in {key}, got {len(vals)}')
    return vals


def _numbers(values: Any, what: str) -> list[float]:
    try:
        return [float(x) for x in values]
    except (TypeError, ValueError):
        raise CalibrationError(f'expected numbers in {what}, got {values!r}') from None


def _fmt_matrix(rows: int, cols: int, vals: Any) -> dict[str, Any]:
    return {'rows': rows, 'cols': cols, 'data': [float(v) for v in vals]}


# ------------------------------------------------------------------------- camera YAML

def camera_model_from_dict(data: dict[str, Any]) -> CameraModel:
    """Parse the camera_calibration_parsers mapping into a validated :class:`CameraModel`."""
    try:
        width = int(data['image_width'])
        height = int(data['image_height'])
    except (KeyError, TypeError, ValueError):
        raise CalibrationError(
            f'expected integer image_width and image_height, got {data.get("image_width")!r}'
            f' and {data.get("image_height")!r}'
        ) from None
    k = _matrix(data, 'camera_matrix', 3, 3)
    d = _matrix(data, 'distortion_coefficients', 1, None)
    r = _matrix(data, 'rectification_matrix', 3, 3) if 'rectification_matrix' in data else None
    p = _matrix(data, 'projection_matrix', 3, 4) if 'projection_matrix' in data else None
    model = CameraModel(
        intrinsics=Intrinsics.from_K(k, width, height),
        distortion=Distortion.create(data.get('distortion_model', 'plumb_bob'), d),
        name=str(data.get('camera_name', 'camera')),
        rectification=tuple(r) if r else IDENTITY9,
        projection=tuple(p) if p else None,
    )
    model.validate()
    return model


def camera_model_to_dict(model: CameraModel) -> dict[str, Any]:
    """The camera_calibration_parsers mapping (same keys and layout as its YAML writer)."""
    return {
        'image_width': model.width,
        'image_height': model.height,
        'camera_name': model.name,
        'camera_matrix': _fmt_matrix(3, 3, model.K.ravel()),
        'distortion_model': model.distortion.model.value,
        'distortion_coefficients': _fmt_matrix(1, len(model.distortion.coeffs),
                                               model.distortion.coeffs),
        'rectification_matrix': _fmt_matrix(3, 3, model.R.ravel()),
        'projection_matrix': _fmt_matrix(3, 4, model.P.ravel()),
    }


def camera_model_to_yaml(model: CameraModel) -> str:
    return yaml.safe_dump(camera_model_to_dict(model), sort_keys=False,
                          default_flow_style=None)


def load_camera_model(path: str | os.PathLike[str]) -> CameraModel:
    try:
        return camera_model_from_dict(load_yaml(path))
    except CalibrationError as exc:
        raise CalibrationError(f'{path}: {exc}') from None


def save_camera_model(path: str | os.PathLike[str], model: CameraModel) -> Path:
    """Validate, then write atomically (previous file kept as ``.bak``)."""
    model.validate()
    return atomic_write_text(path, camera_model_to_yaml(model))


# ---------------------------------------------------------------------- extrinsics YAML

def extrinsics_from_dict(data: dict[str, Any]) -> Extrinsics:
    rot = data.get('rotation')
    tr = data.get('translation')
    if not isinstance(rot, list) or not isinstance(tr, list):
        raise CalibrationError(
            f'expected rotation (9 numbers) and translation (3 numbers), got {rot!r}, {tr!r}'
        )
    return Extrinsics.create(
        _numbers(rot, 'rotation'), _numbers(tr, 'translation'),
        parent=str(data.get('parent', RGB_FRAME)),
        child=str(data.get('child', IR_FRAME)),
    )


def extrinsics_to_yaml(ext: Extrinsics) -> str:
    data = {
        'parent': ext.parent,
        'child': ext.child,
        'rotation': [float(v) for v in ext.rotation],
        'translation': [float(v) for v in ext.translation],
    }
    header = (f'# X_{ext.parent} = R * X_{ext.child} + t; rotation row-major, '
              'translation in metres\n')
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def load_extrinsics(path: str | os.PathLike[str]) -> Extrinsics:
    try:
        return extrinsics_from_dict(load_yaml(path))
    except CalibrationError as exc:
        raise CalibrationError(f'{path}: {exc}') from None


def save_extrinsics(path: str | os.PathLike[str], ext: Extrinsics) -> Path:
    ext.validate()
    return atomic_write_text(path, extrinsics_to_yaml(ext))
