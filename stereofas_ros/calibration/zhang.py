"""Camera calibration: Zhang mono calibration with quality gates, stereo extrinsics, safe
writing of the results, and a report image.

- :func:`calibrate_mono`: ``cv2.calibrateCamera`` (plumb_bob, 5 coefficients) on the views in
  which a board was detected, with per-view reprojection errors, iterative rejection of
  outlier views (RMS above ``reject_k`` x the median, and above ``reject_floor_px``), and
  quality gates (:class:`QualityGates`: views, coverage of the image, RMS, degenerate poses,
  the focal length's standard deviation). A failed gate does not raise: the result says
  ``passed_gates=False`` and why, so a caller can show it; :func:`write_calibration` refuses
  to write it.
- :func:`calibrate_stereo`: ``cv2.stereoCalibrate`` with the mono intrinsics fixed, then
  optionally refined jointly; gives ``T_second_from_first`` (X_second = R X_first + t,
  metres). For the rig, first = IR and second = RGB: T_rgb_from_ir, parent
  ``camera_rgb_optical_frame``, child ``camera_ir_optical_frame``.
- :func:`calibrate_views`: both in one call (the CLI's and the calibration node's entry).
- :func:`write_calibration`: a failed or worse calibration never replaces a good one.
- :func:`render_report` / :func:`report_png`: per-view errors and coverage, per camera.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from stereofas_ros.calibration.boards import Detection, _jacobian_at
from stereofas_ros.camera import (
    CameraModel,
    Distortion,
    DistortionModel,
    Extrinsics,
    Intrinsics,
    save_camera_model,
    save_extrinsics,
)
from stereofas_ros.errors import CalibrationError
from stereofas_ros.files import atomic_write_bytes, atomic_write_text

SUMMARY_FILE = 'summary.yaml'
EXTRINSICS_FILE = 'extrinsics.yaml'
REPORT_FILE = 'report.png'
WORSE_RATIO = 1.2  # a new RMS above 1.2 x the recorded one is "worse" (see write_calibration)
_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)


def optical_frame(name: str) -> str:
    """The optical frame of a camera called ``name``: ``camera_<name>_optical_frame``."""
    return f'camera_{name}_optical_frame'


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


# ---------------------------------------------------------------------------------- mono

@dataclass(frozen=True, eq=False)
class MonoResult:
    """A mono calibration.

    per_view_errors: one RMS reprojection error (px) per *input* view, with the final model
    (rejected views through their own solvePnP pose); NaN where the board was not found.
    kept / rejected / not_found: input view indices. poses: T_cam_from_board of kept views.
    points: image points (N, 2) of the kept and rejected views, for the report.
    coverage_cells: (rows, cols) int counts of kept points per cell of the coverage grid.
    std_intrinsics: standard deviations of (fx, fy, cx, cy) in px (OpenCV's estimate; it
    stays small for degenerate, fronto-parallel data). max_tilt_deg: the largest angle
    between a kept view's board normal and the optical axis; normal_spread_deg: the largest
    angle between two kept views' normals.
    """

    camera: CameraModel
    rms: float
    per_view_errors: tuple[float, ...]
    kept: tuple[int, ...]
    rejected: tuple[int, ...]
    not_found: tuple[int, ...]
    coverage: float
    coverage_cells: np.ndarray
    poses: Mapping[int, Extrinsics]
    points: Mapping[int, np.ndarray]
    std_intrinsics: tuple[float, float, float, float]
    max_tilt_deg: float
    normal_spread_deg: float
    passed_gates: bool
    reasons: tuple[str, ...]

    @property
    def name(self) -> str:
        return self.camera.name

    @property
    def views(self) -> int:
        return len(self.kept)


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
    J = _jacobian_at(H, 0.5 * (obj.min(axis=0) + obj.max(axis=0)))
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


def detections_coverage(detections: Sequence[Detection],
                        image_size: tuple[int, int] | None = None,
                        grid: tuple[int, int] = (8, 6)) -> float:
    """Coverage (see :func:`points_coverage`) of the points of the detections that found the
    board; ``image_size`` defaults to theirs. E.g. for a capture service's progress message."""
    found = [d for d in detections if d.ok]
    if not found:
        return 0.0
    size = image_size or found[0].image_size
    if size is None:
        raise CalibrationError('expected an image size for the coverage, got none')
    return points_coverage([d.points for d in found], size, grid)[0]


def _view_rms(obj: np.ndarray, img: np.ndarray, K: np.ndarray, D: np.ndarray,
              rvec: np.ndarray, tvec: np.ndarray) -> float:
    proj, _ = cv2.projectPoints(obj.astype(np.float64), rvec, tvec, K, D)
    d = proj.reshape(-1, 2) - img.reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def _normal_spread_deg(rvecs: Sequence[np.ndarray]) -> float:
    normals = np.array([cv2.Rodrigues(np.asarray(r, np.float64))[0][:, 2] for r in rvecs])
    if len(normals) < 2:
        return 0.0
    c = np.clip(normals @ normals.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(c.min())))


def _camera_model(K: np.ndarray, D: np.ndarray, size: tuple[int, int], name: str
                  ) -> CameraModel:
    intr = Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                      int(size[0]), int(size[1]))
    d = np.asarray(D, np.float64).ravel()
    coeffs = tuple(float(x) for x in np.concatenate([d, np.zeros(5)])[:5])
    model = CameraModel(intr, Distortion(DistortionModel.PLUMB_BOB, coeffs), name=name)
    model.validate()
    return model


def _calibrate(obj: list[np.ndarray], img: list[np.ndarray], size: tuple[int, int],
               flags: int):
    try:
        out = cv2.calibrateCameraExtended(obj, img, size, None, None, flags=flags,
                                          criteria=_CRITERIA)
    except cv2.error as exc:
        raise CalibrationError(f'expected cv2.calibrateCamera to converge, got: '
                               f'{exc.msg.strip()}') from None
    rms, K, D = out[0], out[1], out[2]
    if not (np.isfinite(rms) and np.all(np.isfinite(K)) and np.all(np.isfinite(D))
            and K[0, 0] > 0 and K[1, 1] > 0):
        raise CalibrationError(f'expected a finite calibration, got rms={rms}, K={K.ravel()}')
    return out


def calibrate_mono(detections: Sequence[Detection], image_size: tuple[int, int] | None = None,
                   *, name: str = 'camera', gates: QualityGates = QualityGates(),
                   reject_k: float = 3.0, reject_floor_px: float = 0.3, flags: int = 0
                   ) -> MonoResult:
    """Calibrate one camera from board detections (one per image, found or not).

    image_size: (width, height); default: the detections'. flags: extra
    ``cv2.calibrateCamera`` flags (default 0: fx, fy, cx, cy, k1, k2, p1, p2, k3).
    Raises :class:`CalibrationError` only when no calibration can be computed at all (fewer
    than 3 views, a numerical failure: then with the degenerate-pose reason if that is why);
    otherwise gates that fail are listed in ``reasons``.
    """
    found = [i for i, d in enumerate(detections) if d.ok and len(d) >= 4]
    not_found = tuple(i for i in range(len(detections)) if i not in set(found))
    if image_size is None:
        sizes = {d.image_size for d in detections if d.image_size is not None}
        if len(sizes) != 1:
            raise CalibrationError(
                f'{name}: expected one image size over all views, got {sorted(sizes)}')
        image_size = sizes.pop()
    size = (int(image_size[0]), int(image_size[1]))
    for i in found:
        s = detections[i].image_size
        if s is not None and tuple(s) != size:
            raise CalibrationError(
                f'{name}: expected every image to be {size[0]}x{size[1]}, got view {i} at'
                f' {s[0]}x{s[1]}')
    if len(found) < 3:
        raise CalibrationError(
            f'{name}: board found in {len(found)} of {len(detections)} images; expected at'
            f' least 3 to calibrate (and {gates.min_views} views to pass the gates)')
    def fronto(tilt: float) -> str:
        return (f'degenerate poses: all {len(found)} views are fronto-parallel (largest tilt'
                f' {tilt:.1f} deg, expected at least {gates.min_tilt_deg:g} deg); tilt the'
                ' board by 20-40 deg about different axes')

    obj = {i: np.asarray(detections[i].object_points, np.float32).reshape(-1, 1, 3)
           for i in found}
    img = {i: np.asarray(detections[i].points, np.float32).reshape(-1, 1, 2) for i in found}
    kept = list(found)
    rejected: list[int] = []
    try:
        while True:
            out = _calibrate([obj[i] for i in kept], [img[i] for i in kept], size, flags)
            rms, K, D, rvecs, tvecs, std_in, _, per_view = out
            errs = np.asarray(per_view, np.float64).ravel()
            med = float(np.median(errs))
            worst = int(np.argmax(errs))
            if (len(kept) > 3 and len(rejected) < len(found) // 3
                    and errs[worst] > max(reject_k * med, reject_floor_px)):
                rejected.append(kept.pop(worst))
                continue
            break
    except CalibrationError as exc:
        h_tilt = float(np.nanmax([view_tilt_deg(detections[i]) for i in found]))
        if h_tilt < gates.min_tilt_deg:
            raise CalibrationError(f'{name}: {fronto(h_tilt)}') from None
        raise CalibrationError(f'{name}: {exc}') from None
    camera = _camera_model(K, D, size, name)
    errors = [float('nan')] * len(detections)
    poses: dict[int, Extrinsics] = {}
    for k, i in enumerate(kept):
        errors[i] = float(errs[k])
        poses[i] = Extrinsics.create(rvecs[k], tvecs[k], parent=optical_frame(name),
                                     child='board')
    for i in rejected:
        ok, rv, tv = cv2.solvePnP(obj[i].astype(np.float64), img[i].astype(np.float64), K, D)
        errors[i] = _view_rms(obj[i], img[i], K, D, rv, tv) if ok else float('inf')
    coverage, cells = points_coverage([img[i] for i in kept], size, gates.coverage_grid)
    spread = _normal_spread_deg(rvecs)
    # the calibrated poses' tilts: fronto-parallel data gives fronto-parallel poses (and a
    # confidently wrong focal length); the homography's tilt is inflated by the distortion
    max_tilt = max(math.degrees(math.acos(min(1.0, abs(p.R[2, 2])))) for p in poses.values())
    std = np.asarray(std_in, np.float64).ravel()
    std4 = tuple(float(x) for x in std[:4]) if std.size >= 4 else (float('nan'),) * 4

    reasons = []
    if len(kept) < gates.min_views:
        extra = f' ({len(rejected)} outliers rejected)' if rejected else ''
        reasons.append(
            f'too few views: {len(kept)} kept of {len(detections)} images{extra}; expected at'
            f' least {gates.min_views}')
    if coverage < gates.min_coverage:
        reasons.append(
            f'poor coverage: detected points cover {coverage:.0%} of the image'
            f' ({gates.coverage_grid[0]}x{gates.coverage_grid[1]} cells), expected at least'
            f' {gates.min_coverage:.0%}; move the board towards the image corners')
    if rms > gates.max_rms:
        reasons.append(f'RMS reprojection error {rms:.3f} px, expected at most'
                       f' {gates.max_rms:g} px')
    if max_tilt < gates.min_tilt_deg:
        reasons.append(fronto(max_tilt))
    elif spread < gates.min_normal_spread_deg:
        reasons.append(
            f'degenerate poses: all board normals within {spread:.1f} deg of each other,'
            f' expected a spread of at least {gates.min_normal_spread_deg:g} deg; tilt the'
            ' board in different directions')
    rel = max(std4[0] / camera.intrinsics.fx, std4[1] / camera.intrinsics.fy)
    if not math.isfinite(rel) or rel > gates.max_focal_rel_std:
        reasons.append(
            f'focal length poorly constrained: std {rel:.2%} of its value, expected at most'
            f' {gates.max_focal_rel_std:.2%}')
    return MonoResult(
        camera=camera, rms=float(rms), per_view_errors=tuple(errors), kept=tuple(kept),
        rejected=tuple(rejected), not_found=not_found, coverage=coverage,
        coverage_cells=cells, poses=poses,
        points={i: img[i].reshape(-1, 2) for i in kept + rejected},
        std_intrinsics=std4, max_tilt_deg=max_tilt, normal_spread_deg=spread,
        passed_gates=not reasons, reasons=tuple(reasons))


# -------------------------------------------------------------------------------- stereo

@dataclass(frozen=True, eq=False)
class StereoResult:
    """Extrinsics between two cameras: ``T_second_from_first`` (X_second = R X_first + t, m).

    rms: the joint reprojection error (px) over both cameras. pairs: the input pair indices
    used; per_pair_errors: their RMS (px, the worse camera); rejected: outlier pairs.
    first / second: the camera models used (refined ones if ``refined``).
    """

    T_second_from_first: Extrinsics
    rms: float
    pairs: tuple[int, ...]
    per_pair_errors: tuple[float, ...]
    rejected: tuple[int, ...]
    first: CameraModel
    second: CameraModel
    refined: bool
    passed_gates: bool
    reasons: tuple[str, ...]


def _common(a: Detection, b: Detection) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    ia = np.asarray(a.ids).ravel()
    ib = np.asarray(b.ids).ravel()
    common, ka, kb = np.intersect1d(ia, ib, assume_unique=True, return_indices=True)
    if len(common) < 6:
        return None
    return (np.asarray(a.object_points, np.float32)[ka].reshape(-1, 1, 3),
            np.asarray(a.points, np.float32)[ka].reshape(-1, 1, 2),
            np.asarray(b.points, np.float32)[kb].reshape(-1, 1, 2))


def calibrate_stereo(first: MonoResult | CameraModel, second: MonoResult | CameraModel,
                     pairs: Sequence[tuple[Detection, Detection]], *, refine: bool = False,
                     gates: QualityGates = QualityGates(), reject_k: float = 3.0,
                     reject_floor_px: float = 0.3) -> StereoResult:
    """``T_second_from_first`` from pairs of detections of the same board pose.

    A pair counts if the board was found in both images (ChArUco: on the corners both saw)
    and, given :class:`MonoResult` s, neither view was rejected as a mono outlier. The mono
    intrinsics are held fixed (``CALIB_FIX_INTRINSIC``); ``refine=True`` then refines
    intrinsics and extrinsics jointly from there. Frames: parent = the second camera's
    optical frame, child = the first's.
    """
    cam1 = first.camera if isinstance(first, MonoResult) else first
    cam2 = second.camera if isinstance(second, MonoResult) else second
    bad = set()
    for m in (first, second):
        if isinstance(m, MonoResult):
            bad |= set(m.rejected)
    usable: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for i, (a, b) in enumerate(pairs):
        if a.ok and b.ok and i not in bad:
            c = _common(a, b)
            if c is not None:
                usable[i] = c
    if len(usable) < 1:
        raise CalibrationError(
            f'stereo {cam1.name}->{cam2.name}: board found in both images of 0 of {len(pairs)}'
            ' pairs; expected at least 1')
    size = (cam1.width, cam1.height)
    K1, D1, K2, D2 = cam1.K, cam1.distortion.array, cam2.K, cam2.distortion.array
    idx = sorted(usable)
    rejected: list[int] = []

    def run(ids: list[int], flags: int, K1, D1, K2, D2, R=None, T=None):
        o = [usable[i][0] for i in ids]
        p1 = [usable[i][1] for i in ids]
        p2 = [usable[i][2] for i in ids]
        R0 = np.eye(3) if R is None else R
        T0 = np.zeros((3, 1)) if T is None else T
        try:
            return cv2.stereoCalibrateExtended(
                o, p1, p2, K1.copy(), D1.copy(), K2.copy(), D2.copy(), size, R0.copy(),
                T0.copy(), flags=flags, criteria=_CRITERIA)
        except cv2.error as exc:
            raise CalibrationError(f'stereo {cam1.name}->{cam2.name}: expected'
                                   f' cv2.stereoCalibrate to converge, got: {exc.msg.strip()}'
                                   ) from None

    while True:
        out = run(idx, cv2.CALIB_FIX_INTRINSIC, K1, D1, K2, D2)
        errs = np.asarray(out[11], np.float64).reshape(len(idx), -1).max(axis=1)
        worst = int(np.argmax(errs))
        if (len(idx) > 3 and len(rejected) < len(usable) // 3
                and errs[worst] > max(reject_k * float(np.median(errs)), reject_floor_px)):
            rejected.append(idx.pop(worst))
            continue
        break
    rms, R, T = out[0], out[5], out[6]
    if refine:
        out = run(idx, cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_USE_EXTRINSIC_GUESS,
                  out[1], out[2], out[3], out[4], R, T)
        rms, R, T = out[0], out[5], out[6]
        errs = np.asarray(out[11], np.float64).reshape(len(idx), -1).max(axis=1)
        cam1 = _camera_model(out[1], out[2], (cam1.width, cam1.height), cam1.name)
        cam2 = _camera_model(out[3], out[4], (cam2.width, cam2.height), cam2.name)
    if not (np.isfinite(rms) and np.all(np.isfinite(R)) and np.all(np.isfinite(T))):
        raise CalibrationError(f'stereo {cam1.name}->{cam2.name}: expected finite extrinsics,'
                               f' got rms={rms}')
    T_ext = Extrinsics.create(R, np.asarray(T).ravel(), parent=optical_frame(cam2.name),
                              child=optical_frame(cam1.name))
    reasons = []
    if len(idx) < gates.min_pairs:
        reasons.append(f'too few stereo pairs: {len(idx)} with the board in both images of'
                       f' {len(pairs)}, expected at least {gates.min_pairs}')
    if rms > gates.max_rms:
        reasons.append(f'stereo RMS {rms:.3f} px, expected at most {gates.max_rms:g} px')
    return StereoResult(T_ext, float(rms), tuple(idx), tuple(float(e) for e in errs),
                        tuple(rejected), cam1, cam2, refine, not reasons, tuple(reasons))


# ------------------------------------------------------------------------------ together

@dataclass(frozen=True, eq=False)
class CalibrationResults:
    """Mono results by camera name (in order: first, second) and the stereo result."""

    mono: Mapping[str, MonoResult]
    stereo: StereoResult | None = None
    gates: QualityGates = field(default_factory=QualityGates)

    @property
    def reasons(self) -> tuple[str, ...]:
        out = [f'{name}: {r}' for name, m in self.mono.items() for r in m.reasons]
        if self.stereo is not None:
            out += [f'stereo: {r}' for r in self.stereo.reasons]
        return tuple(out)

    @property
    def passed_gates(self) -> bool:
        return not self.reasons

    @property
    def cameras(self) -> dict[str, CameraModel]:
        """The models to write: the stereo-refined ones if the stereo step refined them."""
        cams = {name: m.camera for name, m in self.mono.items()}
        if self.stereo is not None and self.stereo.refined:
            cams[self.stereo.first.name] = self.stereo.first
            cams[self.stereo.second.name] = self.stereo.second
        return cams


def calibrate_views(first: Sequence[Detection], second: Sequence[Detection] | None = None,
                    *, names: tuple[str, str] = ('ir', 'rgb'),
                    image_sizes: Sequence[tuple[int, int] | None] = (None, None),
                    gates: QualityGates = QualityGates(), refine_stereo: bool = False,
                    reject_k: float = 3.0, flags: int = 0) -> CalibrationResults:
    """Mono calibration of one or two cameras and, with two, their extrinsics.

    ``first[i]`` and ``second[i]`` are detections of the same board pose (a synchronised
    pair). Returns the results with their gates (see :class:`QualityGates`); raises
    :class:`CalibrationError` only if a calibration cannot be computed at all.
    """
    if second is not None and len(second) != len(first):
        raise CalibrationError(
            f'expected as many second views as first views, got {len(second)} and'
            f' {len(first)}')
    mono = {names[0]: calibrate_mono(first, image_sizes[0], name=names[0], gates=gates,
                                     reject_k=reject_k, flags=flags)}
    stereo = None
    if second is not None:
        mono[names[1]] = calibrate_mono(second, image_sizes[1], name=names[1], gates=gates,
                                        reject_k=reject_k, flags=flags)
        pairs = list(zip(first, second, strict=True))
        stereo = calibrate_stereo(mono[names[0]], mono[names[1]], pairs,
                                  refine=refine_stereo, gates=gates, reject_k=reject_k)
    return CalibrationResults(mono, stereo, gates)


# -------------------------------------------------------------------------------- writing

def read_summary(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``summary.yaml`` of a calibration folder ({} if there is none or it is unreadable)."""
    p = Path(out_dir) / SUMMARY_FILE
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError):
        return {}
    return data if isinstance(data, dict) else {}


def summary_dict(results: CalibrationResults) -> dict[str, Any]:
    """``<name>: {rms, views, ...}`` per camera and ``stereo: {rms, pairs, ...}``."""
    out: dict[str, Any] = {}
    for name, m in results.mono.items():
        out[name] = {'rms': round(m.rms, 6), 'views': m.views, 'rejected': len(m.rejected),
                     'coverage': round(m.coverage, 4), 'width': m.camera.width,
                     'height': m.camera.height, 'passed_gates': m.passed_gates}
    if results.stereo is not None:
        s = results.stereo
        out['stereo'] = {'rms': round(s.rms, 6), 'pairs': len(s.pairs),
                         'first': s.first.name, 'second': s.second.name,
                         'parent': s.T_second_from_first.parent,
                         'child': s.T_second_from_first.child, 'refined': s.refined,
                         'passed_gates': s.passed_gates}
    return out


def _worse(results: CalibrationResults, existing: Mapping[str, Any],
           out_dir: Path, ratio: float) -> list[str]:
    reasons = []
    for name, m in results.mono.items():
        old = existing.get(name)
        if not isinstance(old, dict) or not (out_dir / f'{name}.yaml').exists():
            continue
        if not old.get('passed_gates', True):
            continue  # a forced, failing calibration is no standard to keep
        if (old.get('width'), old.get('height')) not in ((None, None),
                                                         (m.camera.width, m.camera.height)):
            continue
        try:
            r0 = float(old['rms'])
        except (KeyError, TypeError, ValueError):
            continue
        if m.rms > ratio * r0:
            reasons.append(
                f'{name}: RMS {m.rms:.3f} px is worse than the calibration in {out_dir}'
                f' ({r0:.3f} px, limit {ratio:g} x)')
    s = results.stereo
    old = existing.get('stereo')
    if (s is not None and isinstance(old, dict) and (out_dir / EXTRINSICS_FILE).exists()
            and old.get('passed_gates', True)):
        try:
            r0 = float(old['rms'])
        except (KeyError, TypeError, ValueError):
            r0 = float('inf')
        if s.rms > ratio * r0:
            reasons.append(f'stereo: RMS {s.rms:.3f} px is worse than the calibration in'
                           f' {out_dir} ({r0:.3f} px, limit {ratio:g} x)')
    return reasons


def calibration_problems(out_dir: str | os.PathLike[str], results: CalibrationResults,
                         worse_ratio: float = WORSE_RATIO) -> list[str]:
    """Why :func:`write_calibration` would refuse ``results`` for ``out_dir`` (empty: it
    would write): the failed gates, then any camera or stereo result worse than the one
    recorded in the folder (see :func:`write_calibration`)."""
    d = Path(out_dir)
    return list(results.reasons) + _worse(results, read_summary(d), d, worse_ratio)


def write_calibration(out_dir: str | os.PathLike[str], results: CalibrationResults, *,
                      force: bool = False, report: bool = True,
                      worse_ratio: float = WORSE_RATIO) -> dict[str, Path]:
    """Write ``<name>.yaml`` per camera, ``extrinsics.yaml`` (with a stereo result),
    ``summary.yaml`` and (``report``) ``report.png`` into ``out_dir``.

    Safety rules: every file is written atomically and its previous version is kept as
    ``<file>.bak``. Unless ``force``, nothing at all is written (CalibrationError with the
    reasons) when any result fails its gates, or when it is *worse* than the calibration
    already in the folder: a camera's (or the stereo) RMS above ``worse_ratio`` (1.2) x the
    RMS recorded in the folder's summary.yaml for that name, at the same image size (a
    recorded calibration that was itself forced through failing gates does not count). The
    20 % allowance lets a new session with different views replace an equally good one.
    Returns the written paths by key (camera names, 'extrinsics', 'summary', 'report').
    """
    d = Path(out_dir)
    reasons = calibration_problems(d, results, worse_ratio)
    if reasons and not force:
        raise CalibrationError(
            f'refusing to write the calibration to {d} (nothing was written; force to write'
            ' anyway): ' + '; '.join(reasons))
    cams = results.cameras
    for cam in cams.values():
        cam.validate()
    if results.stereo is not None:
        results.stereo.T_second_from_first.validate()
    png = cv2.imencode('.png', render_report(results))[1].tobytes() if report else None
    summary = read_summary(d)
    summary.update(summary_dict(results))
    text = ('# stereofas calibrate: RMS reprojection errors (px) and views of the calibration'
            ' in this folder\n') + yaml.safe_dump(summary, sort_keys=False)
    written: dict[str, Path] = {}
    for name, cam in cams.items():
        written[name] = save_camera_model(d / f'{name}.yaml', cam)
    if results.stereo is not None:
        written['extrinsics'] = save_extrinsics(d / EXTRINSICS_FILE,
                                                results.stereo.T_second_from_first)
    written['summary'] = atomic_write_text(d / SUMMARY_FILE, text)
    if png is not None:
        written['report'] = atomic_write_bytes(d / REPORT_FILE, png)
    return written


# -------------------------------------------------------------------------------- report

PANEL_W = 640
PANEL_H = 400
HEADER_H = 48
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_KEPT = (80, 160, 40)  # BGR
_REJECTED = (40, 40, 220)
_MISSING = (150, 150, 150)
_INK = (30, 30, 30)


def report_size(n_cameras: int) -> tuple[int, int]:
    """(width, height) of the report for ``n_cameras`` cameras."""
    return (2 * PANEL_W, HEADER_H + n_cameras * PANEL_H)


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.45,
          color: tuple[int, int, int] = _INK, thick: int = 1) -> None:
    cv2.putText(img, text, org, _FONT, scale, color, thick, cv2.LINE_AA)


def _bar_panel(m: MonoResult, max_rms: float) -> np.ndarray:
    img = np.full((PANEL_H, PANEL_W, 3), 255, np.uint8)
    status = 'gates passed' if m.passed_gates else 'GATES FAILED'
    _text(img, f'{m.name}: per-view RMS reprojection error (px)  -  {status}', (10, 22), 0.5,
          _INK if m.passed_gates else _REJECTED, 1)
    _text(img, f'RMS {m.rms:.3f} px, {m.views} views kept, {len(m.rejected)} rejected,'
          f' {len(m.not_found)} without board', (10, 42))
    x0, y0, x1, y1 = 50, 60, PANEL_W - 15, PANEL_H - 40
    errs = np.array(m.per_view_errors, np.float64)
    kept_errs = errs[list(m.kept)] if m.kept else np.zeros(0)
    # scaled to the kept views; a rejected view's taller bar is clipped and labelled
    top = max(float(kept_errs.max()) * 1.25 if kept_errs.size else 0.0, 2.0 * m.rms, 0.02)
    digits = 3 if top < 0.1 else 2
    cv2.rectangle(img, (x0, y0), (x1, y1), (200, 200, 200), 1)
    for f in (0.0, 0.5, 1.0):
        y = int(round(y1 - f * (y1 - y0)))
        cv2.line(img, (x0 - 4, y), (x0, y), _INK, 1)
        _text(img, f'{f * top:.{digits}f}', (4, y + 4), 0.35)
    n = max(len(errs), 1)
    step = (x1 - x0) / n
    rejected = set(m.rejected)
    for i, e in enumerate(errs):
        xa = int(x0 + i * step + 0.15 * step)
        xb = max(int(x0 + (i + 1) * step - 0.15 * step), xa + 1)
        if not np.isfinite(e):
            cv2.drawMarker(img, ((xa + xb) // 2, y1 - 6), _MISSING, cv2.MARKER_TILTED_CROSS, 8)
            continue
        h = int(round(min(e / top, 1.0) * (y1 - y0)))
        cv2.rectangle(img, (xa, y1 - h), (xb, y1), _REJECTED if i in rejected else _KEPT, -1)
        if e > top:
            _text(img, f'{e:.2f} px', (xb + 3, y0 + 12), 0.4, _INK)
        if n <= 40 or i % max(1, n // 20) == 0:
            _text(img, str(i), (xa, y1 + 14), 0.3)
    y = int(round(y1 - min(m.rms / top, 1.0) * (y1 - y0)))
    cv2.line(img, (x0, y), (x1, y), (200, 120, 0), 1, cv2.LINE_AA)
    _text(img, f'RMS {m.rms:.3f}', (x1 - 90, max(y - 4, y0 + 12)), 0.4, (200, 120, 0))
    if max_rms < top:
        y = int(round(y1 - max_rms / top * (y1 - y0)))
        cv2.line(img, (x0, y), (x1, y), _REJECTED, 1, cv2.LINE_AA)
        _text(img, f'gate {max_rms:g}', (x0 + 4, y - 4), 0.4, _REJECTED)
    _text(img, 'view index (green kept, red rejected, grey x: board not found)',
          (x0, PANEL_H - 8), 0.4)
    return img


def _coverage_panel(m: MonoResult, gates: QualityGates) -> np.ndarray:
    img = np.full((PANEL_H, PANEL_W, 3), 255, np.uint8)
    w, h = m.camera.width, m.camera.height
    _text(img, f'{m.name}: detected points over the {w}x{h} image - coverage {m.coverage:.0%}'
          f' of {gates.coverage_grid[0]}x{gates.coverage_grid[1]} cells', (10, 22), 0.5)
    box_w, box_h = PANEL_W - 40, PANEL_H - 50
    s = min(box_w / w, box_h / h)
    ox = int((PANEL_W - w * s) / 2)
    oy = 35 + int((box_h - h * s) / 2)
    gx, gy = gates.coverage_grid
    cells = m.coverage_cells
    for r in range(gy):
        for c in range(gx):
            p0 = (ox + int(c * w * s / gx), oy + int(r * h * s / gy))
            p1 = (ox + int((c + 1) * w * s / gx), oy + int((r + 1) * h * s / gy))
            colour = (215, 240, 215) if cells[r, c] else (220, 220, 250)
            cv2.rectangle(img, p0, p1, colour, -1)
            cv2.rectangle(img, p0, p1, (235, 235, 235), 1)
    cv2.rectangle(img, (ox, oy), (ox + int(w * s), oy + int(h * s)), _INK, 1)
    rejected = set(m.rejected)
    for k, (i, pts) in enumerate(sorted(m.points.items())):
        hue = int(180 * k / max(len(m.points), 1))
        colour = _REJECTED if i in rejected else tuple(int(v) for v in cv2.cvtColor(
            np.uint8([[[hue, 220, 190]]]), cv2.COLOR_HSV2BGR)[0, 0])
        q = np.round(np.asarray(pts) * s + (ox, oy)).astype(np.int32)
        for u, v in q:
            cv2.circle(img, (int(u), int(v)), 2, colour, -1, cv2.LINE_AA)
        if len(q) >= 3:
            hull = cv2.convexHull(q.reshape(-1, 1, 2))
            cv2.polylines(img, [hull], True, colour, 1, cv2.LINE_AA)
    return img


def render_report(results: CalibrationResults | Sequence[MonoResult],
                  gates: QualityGates | None = None) -> np.ndarray:
    """The report as an (H, W, 3) uint8 BGR image of :func:`report_size`: a header, then per
    camera a bar chart of per-view errors and the coverage of detected points."""
    if isinstance(results, CalibrationResults):
        mono = list(results.mono.values())
        stereo = results.stereo
        gates = gates or results.gates
        ok = results.passed_gates
    else:
        mono = list(results)
        stereo = None
        gates = gates or QualityGates()
        ok = all(m.passed_gates for m in mono)
    if not mono:
        raise CalibrationError('expected at least one mono result for the report, got none')
    W, H = report_size(len(mono))
    img = np.full((H, W, 3), 245, np.uint8)
    head = f'stereofas calibration: {"all gates passed" if ok else "GATES FAILED"}'
    _text(img, head, (10, 20), 0.55, _INK if ok else _REJECTED, 1)
    if stereo is not None:
        t = stereo.T_second_from_first
        tm = t.t * 1000.0
        line = (f'stereo T_{stereo.second.name}_from_{stereo.first.name}: RMS {stereo.rms:.3f}'
                f' px over {len(stereo.pairs)} pairs, t = ({tm[0]:.2f}, {tm[1]:.2f},'
                f' {tm[2]:.2f}) mm, rotation {t.rotation_angle_deg():.3f} deg'
                f'{", intrinsics refined" if stereo.refined else ""}')
    else:
        line = 'mono calibration only'
    _text(img, line, (10, 40), 0.45)
    for k, m in enumerate(mono):
        y = HEADER_H + k * PANEL_H
        img[y:y + PANEL_H, :PANEL_W] = _bar_panel(m, gates.max_rms)
        img[y:y + PANEL_H, PANEL_W:] = _coverage_panel(m, gates)
        cv2.line(img, (0, y), (W, y), (180, 180, 180), 1)
        cv2.line(img, (PANEL_W, y), (PANEL_W, y + PANEL_H), (180, 180, 180), 1)
    return img


def report_png(path: str | os.PathLike[str],
               results: CalibrationResults | Sequence[MonoResult],
               gates: QualityGates | None = None) -> Path:
    """Write :func:`render_report` to ``path`` (atomically, PNG)."""
    ok, buf = cv2.imencode('.png', render_report(results, gates))
    if not ok:
        raise CalibrationError(f'expected to encode the report as PNG for {path}, got failure')
    return atomic_write_bytes(path, buf.tobytes())
