"""Varied, non-degenerate board poses for synthetic calibration views."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from stereofas_ros.calibration.boards.factory import Board
from stereofas_ros.camera import CameraModel, Extrinsics
from stereofas_ros.errors import CalibrationError


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    return cv2.Rodrigues((np.asarray(axis, np.float64) * angle).reshape(3, 1))[0]


@dataclass(frozen=True)
class _View:
    camera: CameraModel
    T_from_ref: Extrinsics | None = field(default=None)


def _visible(board: Board, T: Extrinsics, views: Sequence[_View], margin_px: float,
             quiet_zone: float, overhang: float = 0.0) -> bool:
    x0, y0, x1, y1 = board.pattern_extent()
    ex0, ey0, ex1, ey1 = board.extent()
    # the pattern plus quiet_zone x the board's margin must be in the image; with an
    # overhang, that region shrinks by that fraction of the pattern's size on each side
    q = quiet_zone
    ox, oy = overhang * (x1 - x0), overhang * (y1 - y0)
    gx = np.linspace(x0 + q * (ex0 - x0) + ox, x1 + q * (ex1 - x1) - ox, 9)
    gy = np.linspace(y0 + q * (ey0 - y0) + oy, y1 + q * (ey1 - y1) - oy, 9)
    border = np.array([(x, y, 0.0) for x in gx for y in (gy[0], gy[-1])]
                      + [(x, y, 0.0) for y in gy for x in (gx[0], gx[-1])])
    for view in views:
        Tc = T if view.T_from_ref is None else _compose(view.T_from_ref, T)
        p = Tc.apply(border)
        if np.any(p[:, 2] <= 0.05):
            return False
        uv = view.camera.project(p)
        if not np.all(np.isfinite(uv)):
            return False
        if (uv[:, 0].min() < margin_px or uv[:, 1].min() < margin_px
                or uv[:, 0].max() > view.camera.width - 1 - margin_px
                or uv[:, 1].max() > view.camera.height - 1 - margin_px):
            return False
    return True


def _compose(a: Extrinsics, b: Extrinsics) -> Extrinsics:
    """a ∘ b without the frame-name check (frames of generated poses are nominal)."""
    r = a.R @ b.R
    t = a.R @ b.t + a.t
    return Extrinsics(tuple(r.ravel().tolist()), tuple(t.tolist()), a.parent, b.child)


def board_pose_sequence(n: int, distance_m: float = 0.5, seed: int = 0, *,
                        board: Board | None = None, camera: CameraModel | None = None,
                        others: Sequence[tuple[CameraModel, Extrinsics]] = (),
                        max_tilt_deg: float = 35.0, min_tilt_deg: float = 15.0,
                        max_roll_deg: float = 15.0, distance_jitter: float = 0.15,
                        margin_px: float = 6.0, quiet_zone: float = 0.25,
                        overhang: float = 0.0,
                        regions: Sequence[tuple[int, int]] | None = None,
                        frame: str | None = None) -> list[Extrinsics]:
    """``n`` varied, non-degenerate board poses ``T_cam_from_board`` (metres).

    Tilts of ``min_tilt_deg`` .. ``max_tilt_deg`` about axes that turn round the optical axis
    (golden-angle steps, so any 3 consecutive poses span different directions), a roll of up
    to ``max_roll_deg``, distances ``distance_m`` x (1 +- ``distance_jitter``), and the board
    centre aimed at a shuffled 3x3 grid of image regions (``regions``: a subset of them as
    (column, row) in {-1, 0, 1}, e.g. the corners only).

    With ``board`` and ``camera`` the board is pushed as far towards that region's image
    edge as it can go while the whole pattern (and ``quiet_zone`` x its margin) stays
    ``margin_px`` inside the image of ``camera`` and of every ``(camera,
    T_other_from_camera)`` in ``others`` (e.g. the RGB camera of a rig, ``T_rgb_from_ir``),
    so the views cover the image. ``overhang``: the fraction of the pattern's width / height
    that may hang out of the image on each side (partial views, for ChArUco boards; 0: the
    whole pattern is seen). Without a camera the board centre is aimed within about
    +-0.25 x the distance.

    The poses' parent frame is ``frame`` (default ``camera_<camera.name>_optical_frame``, or
    'camera'), the child 'board'. Deterministic for a seed.
    """
    if n < 1:
        raise CalibrationError(f'expected n >= 1 poses, got {n}')
    rng = np.random.default_rng(seed)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    phase = rng.uniform(0, 2 * math.pi)
    cells = [(cx, cy) for cy in (-1, 0, 1) for cx in (-1, 0, 1)]
    if regions is not None:
        cells = [(int(cx), int(cy)) for cx, cy in regions]
        if not cells or any(abs(c) > 1 for cell in cells for c in cell):
            raise CalibrationError(f'expected regions in {{-1, 0, 1}}^2, got {regions}')
    order: list[tuple[int, int]] = []
    while len(order) < n:
        order.extend(cells[i] for i in rng.permutation(len(cells)))
    views = []
    if camera is not None:
        views = [_View(camera)] + [_View(c, T) for c, T in others]
    if board is not None:
        bx0, by0, bx1, by1 = board.pattern_extent()
        centre = np.array([0.5 * (bx0 + bx1), 0.5 * (by0 + by1), 0.0])
    else:
        centre = np.zeros(3)
    poses: list[Extrinsics] = []
    parent = frame or (f'camera_{camera.name}_optical_frame' if camera is not None
                       else 'camera')
    for k in range(n):
        az = phase + k * golden
        tilt = math.radians(rng.uniform(min_tilt_deg, max_tilt_deg))
        roll = math.radians(rng.uniform(-max_roll_deg, max_roll_deg))
        R = _rot(np.array([math.cos(az), math.sin(az), 0.0]), tilt) @ _rot(
            np.array([0.0, 0.0, 1.0]), roll)
        d = distance_m * (1.0 + rng.uniform(-distance_jitter, distance_jitter))
        cx, cy = order[k]
        fx = cx * rng.uniform(0.7, 1.0) + (rng.uniform(-0.3, 0.3) if cx == 0 else 0.0)
        fy = cy * rng.uniform(0.7, 1.0) + (rng.uniform(-0.3, 0.3) if cy == 0 else 0.0)
        if views and board is not None:
            cam = views[0].camera
            half = np.array([(cam.width / 2) / cam.intrinsics.fx,
                             (cam.height / 2) / cam.intrinsics.fy])
            T = None
            for _ in range(60):
                for scale in np.linspace(1.0, 0.0, 41):
                    aim = np.array([fx * half[0] * scale, fy * half[1] * scale, 1.0]) * d
                    cand = Extrinsics.create(R, aim - R @ centre, parent, 'board')
                    if _visible(board, cand, views, margin_px, quiet_zone, overhang):
                        T = cand
                        break
                if T is not None:
                    break
                d *= 1.05  # the board does not fit: step back
            if T is None:
                raise CalibrationError(
                    f'expected the board to fit in the image at {distance_m} m, got no pose'
                )
        else:
            aim = np.array([0.25 * fx, 0.18 * fy, 1.0]) * d
            T = Extrinsics.create(R, aim - R @ centre, parent, 'board')
        poses.append(T)
    return poses


def views_tilt_deg(poses: Sequence[Extrinsics]) -> np.ndarray:
    """(n,) angle between each board's normal and the optical axis, degrees."""
    return np.array([math.degrees(math.acos(min(1.0, abs(p.R[2, 2])))) for p in poses])
