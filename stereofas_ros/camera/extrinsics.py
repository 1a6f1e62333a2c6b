"""Rigid transforms named for their direction: ``T_rgb_from_ir`` maps a point in the IR
camera's frame to the RGB camera's frame, ``X_rgb = R @ X_ir + t`` (metres); quaternions."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from stereofas_ros.camera.model import IDENTITY9
from stereofas_ros.contract import IR_FRAME, RGB_FRAME
from stereofas_ros.errors import CalibrationError


@dataclass(frozen=True)
class Extrinsics:
    """Rigid transform ``X_parent = R @ X_child + t`` (metres).

    For ``T_rgb_from_ir`` the parent is the RGB optical frame and the child the IR one (the
    TF convention: a transform stamped with header.frame_id = parent, child_frame_id = child).
    """

    rotation: tuple[float, ...] = IDENTITY9
    translation: tuple[float, ...] = (0.0, 0.0, 0.0)
    parent: str = RGB_FRAME
    child: str = IR_FRAME

    @classmethod
    def create(
        cls,
        R: np.ndarray | Sequence[float],
        t: np.ndarray | Sequence[float],
        parent: str = RGB_FRAME,
        child: str = IR_FRAME,
    ) -> Extrinsics:
        r = np.asarray(R, dtype=np.float64).reshape(-1)
        tt = np.asarray(t, dtype=np.float64).reshape(-1)
        if r.size == 3:  # a Rodrigues vector
            import cv2

            r = cv2.Rodrigues(r.reshape(3, 1))[0].reshape(-1)
        if r.size != 9 or tt.size != 3:
            raise CalibrationError(
                f'expected a 3x3 rotation and a 3-vector translation, got {r.size} and {tt.size}'
                ' values'
            )
        ext = cls(tuple(float(x) for x in r), tuple(float(x) for x in tt), parent, child)
        ext.validate()
        return ext

    @property
    def R(self) -> np.ndarray:
        return np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)

    @property
    def t(self) -> np.ndarray:
        return np.asarray(self.translation, dtype=np.float64)

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def validate(self, tol: float = 1e-5) -> None:
        """Raise :class:`CalibrationError` unless R is a proper rotation and all is finite."""
        r = self.R
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(self.t))):
            raise CalibrationError('expected finite extrinsics, got NaN or infinity')
        err = float(np.max(np.abs(r @ r.T - np.eye(3))))
        det = float(np.linalg.det(r))
        if err > tol or abs(det - 1.0) > tol:
            raise CalibrationError(
                f'expected a rotation matrix (R R^T = I, det R = 1), got |R R^T - I| = {err:.2e},'
                f' det R = {det:.6f}'
            )

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) child-frame points to (..., 3) parent-frame points."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.R.T + self.t

    def inverse(self) -> Extrinsics:
        """The transform in the other direction (parent and child swapped)."""
        r = self.R.T
        t = -r @ self.t
        return Extrinsics(tuple(r.ravel().tolist()), tuple(t.tolist()), self.child, self.parent)

    def compose(self, other: Extrinsics) -> Extrinsics:
        """``self ∘ other``: first ``other`` (c -> b), then ``self`` (b -> a); gives c -> a."""
        if other.parent != self.child:
            raise CalibrationError(
                f'expected other.parent == self.child to compose, got {other.parent!r} and'
                f' {self.child!r}'
            )
        r = self.R @ other.R
        t = self.R @ other.t + self.t
        return Extrinsics(tuple(r.ravel().tolist()), tuple(t.tolist()), self.parent, other.child)

    def rotation_angle_deg(self) -> float:
        """Angle of the rotation, degrees."""
        c = (np.trace(self.R) - 1.0) / 2.0
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix to a unit quaternion (4,) float64 ``(x, y, z, w)``, w >= 0.

    Shepperd's method: solves from the largest of trace and diagonal, so it stays accurate
    for every angle, 180 degrees included.
    """
    m = np.asarray(R, dtype=np.float64).reshape(3, 3)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    i = int(np.argmax([tr, m[0, 0], m[1, 1], m[2, 2]]))
    if i == 0:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif i == 1:
        s = 2.0 * math.sqrt(max(1.0 + m[0, 0] - m[1, 1] - m[2, 2], 0.0))
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif i == 2:
        s = 2.0 * math.sqrt(max(1.0 - m[0, 0] + m[1, 1] - m[2, 2], 0.0))
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(max(1.0 - m[0, 0] - m[1, 1] + m[2, 2], 0.0))
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    quat = np.asarray(q) / np.linalg.norm(q)
    return -quat if quat[3] < 0 else quat


def matrix_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Quaternion ``(x, y, z, w)`` (any non-zero norm; normalised here) to a (3, 3) rotation."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


QUATERNION_NORM_TOLERANCE = 1e-3
"""How far a received quaternion's norm may be from 1 (float32 round trips, printed digits)
before it is refused: a larger error is a bug upstream, not rounding, and normalising it
silently would hide it."""


def extrinsics_from_transform(msg: Any) -> Extrinsics:
    """A validated :class:`Extrinsics` from anything shaped like a TransformStamped (an rclpy
    or a rosbags message): parent = header.frame_id, child = child_frame_id, metres.

    A quaternion whose norm is within :data:`QUATERNION_NORM_TOLERANCE` of 1 is normalised;
    raises :class:`CalibrationError` if it is further from a unit quaternion (or zero, or not
    finite).
    """
    r, tr = msg.transform.rotation, msg.transform.translation
    q = np.array([r.x, r.y, r.z, r.w], dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not (math.isfinite(norm) and norm > 1e-12):
        raise CalibrationError(f'expected a finite non-zero quaternion, got {q.tolist()}')
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        raise CalibrationError(f'expected a unit quaternion (norm 1 +- '
                               f'{QUATERNION_NORM_TOLERANCE:g}), got norm {norm:.6g} for'
                               f' {q.tolist()}')
    return Extrinsics.create(matrix_from_quaternion(q), [tr.x, tr.y, tr.z],
                             parent=msg.header.frame_id, child=msg.child_frame_id)
