"""Quality gates of a calibration and the figures they judge: coverage of the image by the
detected points, the tilt of the views, the spread of the board normals."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from stereofas_ros.calibration.boards import Detection, jacobian_at


@dataclass(frozen=True)
class QualityGates:
    """What a calibration must meet before it may replace the files on disk.

    min_views: views kept after outlier rejection. min_coverage: fraction of a
    ``coverage_grid`` (columns, rows) of image cells holding a detected point. max_rms: px.
    min_tilt_deg: at least one view must be tilted this much (else: all fronto-parallel,
    focal length and distance are not separable). min_normal_spread_deg: the board normals
    must differ by this much (parallel boards are degenerate whatever their tilt).
    max_focal_rel_std: the focal length's standard deviation over its value. min_pairs:
    stereo pairs (board found in both images).
    """

    min_views: int = 10
    min_coverage: float = 0.5
    max_rms: float = 1.0
    min_tilt_deg: float = 10.0
    min_normal_spread_deg: float = 10.0
    max_focal_rel_std: float = 0.01
    coverage_grid: tuple[int, int] = (8, 6)
    min_pairs: int = 5


DEFAULT_GATES = QualityGates()
"""The default gates (one shared instance, the default argument of the calibrations)."""


def fronto_parallel_reason(views: int, max_tilt_deg: float, gates: QualityGates) -> str:
    """The failed tilt gate: all ``views`` fronto-parallel, none tilted beyond
    ``max_tilt_deg`` (deg), and what to do about it."""
    return (f'degenerate poses: all {views} views are fronto-parallel (largest tilt'
            f' {max_tilt_deg:.1f} deg, expected at least {gates.min_tilt_deg:g} deg); tilt the'
            ' board by 20-40 deg about different axes')


def mono_gate_reasons(gates: QualityGates, *, images: int, found: int, kept: int,
                      rejected: int, coverage: float, rms: float, max_tilt_deg: float,
                      normal_spread_deg: float, focal_rel_std: float) -> list[str]:
    """Why a mono calibration fails ``gates`` (empty: it passes).

    images: input views; found: views with the board; kept / rejected: views kept and
    rejected as outliers; coverage: fraction of the coverage grid hit (see
    :func:`points_coverage`); rms: px; max_tilt_deg / normal_spread_deg: of the calibrated
    poses (deg); focal_rel_std: the larger of std(fx) / fx and std(fy) / fy.
    """
    reasons = []
    if kept < gates.min_views:
        extra = f' ({rejected} outliers rejected)' if rejected else ''
        reasons.append(
            f'too few views: {kept} kept of {images} images{extra}; expected at'
            f' least {gates.min_views}')
    if coverage < gates.min_coverage:
        reasons.append(
            f'poor coverage: detected points cover {coverage:.0%} of the image'
            f' ({gates.coverage_grid[0]}x{gates.coverage_grid[1]} cells), expected at least'
            f' {gates.min_coverage:.0%}; move the board towards the image corners')
    if rms > gates.max_rms:
        reasons.append(f'RMS reprojection error {rms:.3f} px, expected at most'
                       f' {gates.max_rms:g} px')
    if max_tilt_deg < gates.min_tilt_deg:
        reasons.append(fronto_parallel_reason(found, max_tilt_deg, gates))
    elif normal_spread_deg < gates.min_normal_spread_deg:
        reasons.append(
            f'degenerate poses: all board normals within {normal_spread_deg:.1f} deg of each'
            f' other, expected a spread of at least {gates.min_normal_spread_deg:g} deg; tilt'
            ' the board in different directions')
    if not math.isfinite(focal_rel_std) or focal_rel_std > gates.max_focal_rel_std:
        reasons.append(
            f'focal length poorly constrained: std {focal_rel_std:.2%} of its value, expected'
            f' at most {gates.max_focal_rel_std:.2%}')
    return reasons


def stereo_gate_reasons(gates: QualityGates, *, used: int, pairs: int, rms: float
                        ) -> list[str]:
    """Why a stereo calibration fails ``gates`` (empty: it passes): ``used`` of ``pairs``
    pairs calibrated with a joint RMS of ``rms`` px."""
    reasons = []
    if used < gates.min_pairs:
        reasons.append(f'too few stereo pairs: {used} with the board in both images of'
                       f' {pairs}, expected at least {gates.min_pairs}')
    if rms > gates.max_rms:
        reasons.append(f'stereo RMS {rms:.3f} px, expected at most {gates.max_rms:g} px')
    return reasons


def view_tilt_deg(detection: Detection) -> float:
    """Tilt of the board in one view (deg) from its homography alone (no intrinsics).

    The board -> image map's Jacobian at the board centre is a scaled rotation for a board
    parallel to the image plane; its singular values s1 >= s2 give cos(tilt) = s2 / s1
    (square pixels assumed). A rough, calibration-free figure (e.g. to coach a user while
    capturing): lens distortion alone makes a fronto-parallel board near the image border
    look tilted by several degrees (6 deg for the paper's RGB camera). The gates use the
    calibrated poses instead.
    """
    obj = np.asarray(detection.object_points, np.float64)[:, :2]
    pts = np.asarray(detection.points, np.float64)
    H, _ = cv2.findHomography(obj, pts, 0)
    if H is None:
        return float('nan')
    J = jacobian_at(H, 0.5 * (obj.min(axis=0) + obj.max(axis=0)))
    s = np.linalg.svd(J, compute_uv=False)
    return float(np.degrees(np.arccos(np.clip(s[1] / s[0], 0.0, 1.0))))


def points_coverage(points: Sequence[np.ndarray], size: tuple[int, int],
                    grid: tuple[int, int] = (8, 6)) -> tuple[float, np.ndarray]:
    """Fraction of a ``grid`` (columns, rows) of cells of a ``size`` (width, height) image
    that hold at least one of the (N, 2) pixel arrays' points, and the (rows, columns) counts.
    """
    w, h = size
    gx, gy = grid
    cells = np.zeros((gy, gx), np.int64)
    for p in points:
        p = np.asarray(p, np.float64).reshape(-1, 2)
        ix = np.clip((p[:, 0] + 0.5) * gx // w, 0, gx - 1).astype(int)
        iy = np.clip((p[:, 1] + 0.5) * gy // h, 0, gy - 1).astype(int)
        np.add.at(cells, (iy, ix), 1)
    return float(np.count_nonzero(cells)) / cells.size, cells


def normal_spread_deg(rvecs: Sequence[np.ndarray]) -> float:
    """The largest angle (deg) between two boards' normals, from the views' rotation vectors
    ``rvecs`` (3,) or (3, 1) (``T_cam_from_board``); 0 for fewer than two views."""
    normals = np.array([cv2.Rodrigues(np.asarray(r, np.float64))[0][:, 2] for r in rvecs])
    if len(normals) < 2:
        return 0.0
    c = np.clip(normals @ normals.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))
