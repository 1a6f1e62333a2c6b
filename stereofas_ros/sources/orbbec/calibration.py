"""An Orbbec device's factory calibration as the project's CameraModel and Extrinsics.

The SDK gives per stream intrinsics (fx, fy, cx, cy, width, height), eight distortion values
(k1..k6, p1, p2: Brown-Conrady, with k4..k6 the rational model's denominator) and the
depth-to-colour extrinsic, rotation row-major and translation in **millimetres**. Here the
distortion becomes ROS plumb_bob ``[k1, k2, p1, p2, k3]`` (k4, k5, k6 are dropped, which a
note says when they are not zero) and the translation metres. The SDK binds the IR sensor to
the depth sensor's extrinsic, so depth-to-colour is T_rgb_from_ir.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stereofas_ros.camera import CameraModel, Distortion, Extrinsics, Intrinsics
from stereofas_ros.contract import IR_FRAME, RGB_FRAME

MM = 1e-3
SNAP_TOL = 1e-4  # float32 storage and a printed calibration are well within this


def camera_model(fx: float, fy: float, cx: float, cy: float, width: int, height: int,
                 k1_k6_p1_p2: Sequence[float], name: str) -> tuple[CameraModel, str]:
    """The model and a note ('' when nothing was dropped)."""
    k1, k2, k3, k4, k5, k6, p1, p2 = (float(v) for v in k1_k6_p1_p2)
    model = CameraModel(Intrinsics(float(fx), float(fy), float(cx), float(cy), int(width),
                                   int(height)),
                        Distortion.create('plumb_bob', (k1, k2, p1, p2, k3)), name=name)
    model.intrinsics.validate()
    dropped = {n: v for n, v in (('k4', k4), ('k5', k5), ('k6', k6)) if v != 0.0}
    note = ''
    if dropped:
        note = (f'{name}: the factory calibration has rational-model terms that plumb_bob drops'
                f' ({", ".join(f"{n}={v:g}" for n, v in dropped.items())})')
    return model, note


def extrinsics_from_mm(rotation: Sequence[float], translation_mm: Sequence[float],
                       parent: str = RGB_FRAME, child: str = IR_FRAME) -> Extrinsics:
    """X_parent = R X_child + t with t given in millimetres (the SDK's unit). R is stored as
    float32: one within SNAP_TOL of a rotation is snapped to the nearest one; any other is
    left for Extrinsics to refuse."""
    r = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    if np.all(np.isfinite(r)) and np.abs(r @ r.T - np.eye(3)).max() < SNAP_TOL:
        u, _, vt = np.linalg.svd(r)
        if np.linalg.det(u @ vt) > 0:
            r = u @ vt
    return Extrinsics.create(r.ravel(),
                             [float(v) * MM for v in translation_mm], parent, child)
