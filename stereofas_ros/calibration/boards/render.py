"""The analytic ray-cast renderer of boards and their ground-truth image points."""

from __future__ import annotations

import numpy as np

from stereofas_ros.calibration.boards.antialias import Footprint, band_coverage
from stereofas_ros.calibration.boards.factory import Board
from stereofas_ros.camera import CameraModel, Extrinsics
from stereofas_ros.errors import CalibrationError


def board_coordinates(camera: CameraModel, T_cam_from_board: Extrinsics
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each pixel centre's ray meets the board plane.

    Returns (x, y, valid): (H, W) float64 board coordinates (metres) and a bool mask of the
    pixels whose ray hits the plane in front of the camera.
    """
    rays = camera.pixel_rays()
    R = T_cam_from_board.R
    t = T_cam_from_board.t
    n = R[:, 2]
    denom = rays[..., 0] * n[0] + rays[..., 1] * n[1] + n[2]
    num = float(n @ t)
    with np.errstate(divide='ignore', invalid='ignore'):
        lam = num / denom
    valid = np.isfinite(lam) & (lam > 0)
    lam = np.where(valid, lam, 0.0)
    px = lam * rays[..., 0] - t[0]
    py = lam * rays[..., 1] - t[1]
    pz = lam - t[2]
    x = R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz  # R^T (X - t)
    y = R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz
    return x, y, valid


def render_board(board: Board, camera: CameraModel, T_cam_from_board: Extrinsics, *,
                 ink: float = 0.08, paper: float = 0.9, background: float = 0.35,
                 supersample: int = 3) -> np.ndarray:
    """Ray-cast the board as seen by ``camera``; (H, W) float32 in [0, 1].

    Each pixel is the mean of ``supersample``^2 sub-pixel boxes; each box's ink coverage is
    evaluated analytically (signed distance to the nearest edge over the box's extent along
    the edge normal, through the local Jacobian of the pixel -> board map), so edges and
    corners are anti-aliased without sampling noise; the sub-pixel boxes are placed in the
    board plane with the same Jacobian (exact to second order). ``ink`` / ``paper`` are the
    reflectances of print and paper (swap them for a light-on-dark board), ``background`` is
    what lies outside the board's paper. Distortion comes from the camera's pixel rays.
    """
    if supersample < 1:
        raise CalibrationError(f'expected supersample >= 1, got {supersample}')
    x, y, valid = board_coordinates(camera, T_cam_from_board)
    out = np.full(x.shape, np.float32(background), np.float32)
    x0, y0, x1, y1 = (np.float32(v) for v in board.extent())
    dxu = np.gradient(x, axis=1).astype(np.float32)
    dxv = np.gradient(x, axis=0).astype(np.float32)
    dyu = np.gradient(y, axis=1).astype(np.float32)
    dyv = np.gradient(y, axis=0).astype(np.float32)
    on_board = valid & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    rows = np.nonzero(on_board.any(axis=1))[0]
    cols = np.nonzero(on_board.any(axis=0))[0]
    if rows.size == 0:
        return out
    h, w = x.shape
    crop = (slice(max(rows[0] - 2, 0), min(rows[-1] + 3, h)),
            slice(max(cols[0] - 2, 0), min(cols[-1] + 3, w)))
    fp = Footprint(dxu[crop], dxv[crop], dyu[crop], dyv[crop], 1.0 / supersample)
    xf = x[crop].astype(np.float32)
    yf = y[crop].astype(np.float32)
    offs = ((np.arange(supersample, dtype=np.float32) + 0.5) / supersample - 0.5)
    acc_ink = np.zeros(xf.shape, np.float32)
    acc_on = np.zeros(xf.shape, np.float32)
    for dv in offs:
        for du in offs:
            sx = xf + du * fp.dxu + dv * fp.dxv
            sy = yf + du * fp.dyu + dv * fp.dyv
            on = band_coverage(sx, x0, x1, fp.wx)
            on *= band_coverage(sy, y0, y1, fp.wy)
            acc_on += on
            on *= board.ink(sx, sy, fp)
            acc_ink += on
    k = np.float32(1.0 / supersample ** 2)
    img = (np.float32(background) + (k * acc_on) * np.float32(paper - background)
           + (k * acc_ink) * np.float32(ink - paper))
    img = np.where(valid[crop] & np.isfinite(img), img, np.float32(background))
    out[crop] = np.clip(img, 0.0, 1.0)
    return out


def project_board(board: Board, camera: CameraModel, T_cam_from_board: Extrinsics
                  ) -> np.ndarray:
    """Ground-truth image points: (N, 2) float64 projections of ``board.object_points()``."""
    return camera.project(T_cam_from_board.apply(board.object_points().astype(np.float64)))
