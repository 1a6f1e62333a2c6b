"""Camera calibration: Zhang mono calibration with quality gates, and stereo extrinsics.

- :func:`calibrate_mono`: ``cv2.calibrateCamera`` on the views in which a board was detected
  (images without one are skipped, those with one must share one size), with the
  distortion model chosen by the held-out error or forced (``lens_model``), per-view
  reprojection errors, iterative rejection of outlier views (RMS above ``reject_k`` x the
  median, and above ``reject_floor_px``), per-parameter standard deviations, and quality
  gates (:class:`QualityGates`: views, coverage of the image, RMS, degenerate poses,
  the focal length's standard deviation). A failed gate does not raise: the result says
  ``passed_gates=False`` and why, so a caller can show it; ``write_calibration`` refuses
  to write it.
- :func:`calibrate_stereo`: ``cv2.stereoCalibrate`` with the mono intrinsics fixed, then
  optionally refined jointly; gives ``T_second_from_first`` (X_second = R X_first + t,
  metres). For the rig, first = IR and second = RGB: T_rgb_from_ir, parent
  ``camera_rgb_optical_frame``, child ``camera_ir_optical_frame``.
- :func:`calibrate_views`: both in one call (the CLI's and the calibration node's entry).

The results are in ``results``, the gates in ``quality``, the files in ``files`` and the
report image in ``report``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from stereofas_ros.calibration.boards import Detection
from stereofas_ros.calibration.lens_model import (
    CRITERIA,
    STD_NAMES,
    LensModel,
    calibrate,
    choose_model,
    determinable_models,
    joint_flags,
    parameter_std,
    parse_model,
    radial_reach,
    uncertainty_warnings,
    unobservable_terms,
)
from stereofas_ros.calibration.quality import (
    DEFAULT_GATES,
    QualityGates,
    fronto_parallel_reason,
    mono_gate_reasons,
    normal_spread_deg,
    points_coverage,
    stereo_gate_reasons,
    view_tilt_deg,
)
from stereofas_ros.calibration.results import CalibrationResults, MonoResult, StereoResult
from stereofas_ros.camera import (
    CameraModel,
    Distortion,
    DistortionModel,
    Extrinsics,
    Intrinsics,
)
from stereofas_ros.errors import CalibrationError

_LISTED = 12  # files named per image size in the mixed-sizes error


def optical_frame(name: str) -> str:
    """The optical frame of a camera called ``name``: ``camera_<name>_optical_frame``."""
    return f'camera_{name}_optical_frame'


def _view_rms(obj: np.ndarray, img: np.ndarray, K: np.ndarray, D: np.ndarray,
              rvec: np.ndarray, tvec: np.ndarray) -> float:
    proj, _ = cv2.projectPoints(obj.astype(np.float64), rvec, tvec, K, D)
    d = proj.reshape(-1, 2) - img.reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def _camera_model(K: np.ndarray, D: np.ndarray, size: tuple[int, int], name: str
                  ) -> CameraModel:
    intr = Intrinsics(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                      int(size[0]), int(size[1]))
    d = np.asarray(D, np.float64).ravel()
    # OpenCV gives 5 coefficients, 8 with CALIB_RATIONAL_MODEL
    kind = DistortionModel.RATIONAL_POLYNOMIAL if d.size >= 8 else DistortionModel.PLUMB_BOB
    coeffs = tuple(float(x) for x in np.concatenate([d, np.zeros(8)])[:kind.n_coeffs])
    model = CameraModel(intr, Distortion(kind, coeffs), name=name)
    model.validate()
    return model


def image_size_of(detections: Sequence[Detection], labels: Sequence[str], name: str
                  ) -> tuple[int, int]:
    """The one (width, height) of the images in which the board was found; raises
    :class:`CalibrationError` naming the files of each size if they differ (images without a
    board do not count: they are skipped whatever their size)."""
    by_size: dict[tuple[int, int], list[str]] = {}
    for d, label in zip(detections, labels, strict=True):
        if d.ok and d.image_size is not None:
            by_size.setdefault((int(d.image_size[0]), int(d.image_size[1])), []).append(label)
    if len(by_size) == 1:
        return next(iter(by_size))
    if not by_size:
        raise CalibrationError(f'{name}: expected the board in at least 3 images, got none')
    parts = []
    for (w, h), files in sorted(by_size.items(), key=lambda kv: -len(kv[1])):
        more = f' and {len(files) - _LISTED} more' if len(files) > _LISTED else ''
        parts.append(f'{w}x{h}: {", ".join(files[:_LISTED])}{more}')
    raise CalibrationError(f'{name}: expected one image size over the images with a board, got'
                           f' {len(by_size)} sizes: ' + '; '.join(parts))


def calibrate_mono(detections: Sequence[Detection], image_size: tuple[int, int] | None = None,
                   *, name: str = 'camera', gates: QualityGates = DEFAULT_GATES,
                   reject_k: float = 3.0, reject_floor_px: float = 0.3, flags: int = 0,
                   model: str | LensModel | None = None,
                   labels: Sequence[str] | None = None) -> MonoResult:
    """Calibrate one camera from board detections (one per image, found or not).

    image_size: (width, height); default: that of the images with a board (which must all
    have one size; images without a board are skipped, whatever their size). labels: a
    name per image (file names) for the messages and ``skipped``; default 'view <i>'.
    model: the distortion model (:class:`LensModel` or its name); None / 'auto': chosen by
    the held-out error (:func:`choose_model`). flags: extra ``cv2.calibrateCamera`` flags.
    Raises :class:`CalibrationError` only when no calibration can be computed at all (fewer
    than 3 views, a numerical failure: then with the degenerate-pose reason if that is why;
    mixed image sizes); otherwise gates that fail are listed in ``reasons``.
    """
    if not detections:
        raise CalibrationError(
            f'{name}: expected at least {gates.min_views} views (min_views; 3 to calibrate at'
            ' all), got 0 views')
    labels = list(labels) if labels is not None else [f'view {i}' for i in
                                                      range(len(detections))]
    if len(labels) != len(detections):
        raise CalibrationError(f'{name}: expected a label per view, got {len(labels)} for'
                               f' {len(detections)}')
    forced = parse_model(model)
    found = [i for i, d in enumerate(detections) if d.ok and len(d) >= 4]
    not_found = tuple(i for i in range(len(detections)) if i not in set(found))
    skipped = {labels[i]: detections[i].reason or 'board not found' for i in not_found}
    if len(found) < 3:
        raise CalibrationError(
            f'{name}: board found in {len(found)} of {len(detections)} images; expected at'
            f' least 3 to calibrate (and {gates.min_views} views to pass the gates)')
    if image_size is None:
        image_size = image_size_of(detections, labels, name)
    size = (int(image_size[0]), int(image_size[1]))
    for i in found:
        s = detections[i].image_size
        if s is not None and tuple(s) != size:
            raise CalibrationError(
                f'{name}: expected every image to be {size[0]}x{size[1]}, got {labels[i]} at'
                f' {s[0]}x{s[1]}')

    obj = {i: np.asarray(detections[i].object_points, np.float32).reshape(-1, 1, 3)
           for i in found}
    img = {i: np.asarray(detections[i].points, np.float32).reshape(-1, 1, 2) for i in found}
    # outliers against the richest model the views determine (a too simple one leaves
    # systematic errors at the image border that would reject the border views)
    unobs = unobservable_terms(len(found), radial_reach([img[i] for i in found], size))
    reject_model = forced or determinable_models(unobs)[-1]
    reject_flags = reject_model.flags | flags
    kept = list(found)
    rejected: list[int] = []
    try:
        while True:
            out = calibrate([obj[i] for i in kept], [img[i] for i in kept], size, reject_flags)
            errs = np.asarray(out[7], np.float64).ravel()
            med = float(np.median(errs))
            worst = int(np.argmax(errs))
            if (len(kept) > 3 and len(rejected) < len(found) // 3
                    and errs[worst] > max(reject_k * med, reject_floor_px)):
                rejected.append(kept.pop(worst))
                continue
            break
        choice, out = choose_model([obj[i] for i in kept], [img[i] for i in kept], size,
                                   forced, flags, known={reject_model: out})
    except CalibrationError as exc:
        h_tilt = float(np.nanmax([view_tilt_deg(detections[i]) for i in found]))
        if h_tilt < gates.min_tilt_deg:
            raise CalibrationError(
                f'{name}: {fronto_parallel_reason(len(found), h_tilt, gates)}') from None
        raise CalibrationError(f'{name}: {exc}') from None
    rms, K, D, rvecs, tvecs, std_in, _, per_view = out
    errs = np.asarray(per_view, np.float64).ravel()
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
    spread = normal_spread_deg(rvecs)
    # the calibrated poses' tilts: fronto-parallel data gives fronto-parallel poses (and a
    # confidently wrong focal length); the homography's tilt is inflated by the distortion
    max_tilt = max(math.degrees(math.acos(min(1.0, abs(p.R[2, 2])))) for p in poses.values())
    sd = np.asarray(std_in, np.float64).ravel()
    std4 = ((float(sd[0]), float(sd[1]), float(sd[2]), float(sd[3])) if sd.size >= 4
            else (float('nan'),) * 4)
    rel = max(std4[0] / camera.intrinsics.fx, std4[1] / camera.intrinsics.fy)
    std = parameter_std(choice.model, std_in, flags)
    i0 = camera.intrinsics
    values = {'fx': i0.fx, 'fy': i0.fy, 'cx': i0.cx, 'cy': i0.cy,
              **dict(zip(STD_NAMES[4:], camera.distortion.coeffs, strict=False))}
    reasons = mono_gate_reasons(
        gates, images=len(detections), found=len(found), kept=len(kept),
        rejected=len(rejected), coverage=coverage, rms=rms, max_tilt_deg=max_tilt,
        normal_spread_deg=spread, focal_rel_std=rel)
    return MonoResult(
        camera=camera, rms=float(rms), per_view_errors=tuple(errors), kept=tuple(kept),
        rejected=tuple(rejected), not_found=not_found, coverage=coverage,
        coverage_cells=cells, poses=poses,
        points={i: img[i].reshape(-1, 2) for i in kept + rejected},
        std_intrinsics=std4, max_tilt_deg=max_tilt, normal_spread_deg=spread,
        passed_gates=not reasons, reasons=tuple(reasons), model=choice, std=std,
        warnings=tuple(uncertainty_warnings(values, std)), skipped=skipped,
        labels=tuple(labels))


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
                     gates: QualityGates = DEFAULT_GATES, reject_k: float = 3.0,
                     reject_floor_px: float = 0.3) -> StereoResult:
    """``T_second_from_first`` from pairs of detections of the same board pose.

    A pair counts if the board was found in both images (ChArUco: on the corners both saw)
    and, given :class:`MonoResult` s, neither view was rejected as a mono outlier. The mono
    intrinsics are held fixed (``CALIB_FIX_INTRINSIC``); ``refine=True`` then refines
    intrinsics and extrinsics jointly from there (keeping the mono results' distortion
    models, see :func:`joint_flags`). Frames: parent = the second camera's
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

    def run(ids: list[int], flags: int, K1: np.ndarray, D1: np.ndarray, K2: np.ndarray,
            D2: np.ndarray, R: np.ndarray | None = None, T: np.ndarray | None = None) -> Any:
        """cv2.stereoCalibrateExtended on the pairs ``ids``: its tuple."""
        o = [usable[i][0] for i in ids]
        p1 = [usable[i][1] for i in ids]
        p2 = [usable[i][2] for i in ids]
        R0 = np.eye(3) if R is None else R
        T0 = np.zeros((3, 1)) if T is None else T
        try:
            return cv2.stereoCalibrateExtended(
                o, p1, p2, K1.copy(), D1.copy(), K2.copy(), D2.copy(), size, R0.copy(),
                T0.copy(), flags=flags, criteria=CRITERIA)
        except cv2.error as exc:
            raise CalibrationError(f'stereo {cam1.name}->{cam2.name}: expected'
                                   f' cv2.stereoCalibrate to converge, got: {exc.msg.strip()}'
                                   ) from None

    while True:
        out = run(idx, cv2.CALIB_FIX_INTRINSIC, K1, D1, K2, D2)
        errs = np.asarray(out[11], np.float64).reshape(len(idx), -1).max(axis=1)
        worst = int(np.argmax(errs))
        if not (len(idx) > 3 and len(rejected) < len(usable) // 3
                and errs[worst] > max(reject_k * float(np.median(errs)), reject_floor_px)):
            break
        rejected.append(idx.pop(worst))
    rms, R, T = out[0], out[5], out[6]
    if refine:
        models = [m.model.model if isinstance(m, MonoResult) else LensModel.FULL
                  for m in (first, second)]
        out = run(idx, cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_USE_EXTRINSIC_GUESS
                  | joint_flags(*models), out[1], out[2], out[3], out[4], R, T)
        rms, R, T = out[0], out[5], out[6]
        errs = np.asarray(out[11], np.float64).reshape(len(idx), -1).max(axis=1)
        cam1 = _camera_model(out[1], out[2], (cam1.width, cam1.height), cam1.name)
        cam2 = _camera_model(out[3], out[4], (cam2.width, cam2.height), cam2.name)
    if not (np.isfinite(rms) and np.all(np.isfinite(R)) and np.all(np.isfinite(T))):
        raise CalibrationError(f'stereo {cam1.name}->{cam2.name}: expected finite extrinsics,'
                               f' got rms={rms}')
    T_ext = Extrinsics.create(R, np.asarray(T).ravel(), parent=optical_frame(cam2.name),
                              child=optical_frame(cam1.name))
    reasons = stereo_gate_reasons(gates, used=len(idx), pairs=len(pairs), rms=rms)
    return StereoResult(T_ext, float(rms), tuple(idx), tuple(float(e) for e in errs),
                        tuple(rejected), cam1, cam2, refine, not reasons, tuple(reasons))


def calibrate_views(first: Sequence[Detection], second: Sequence[Detection] | None = None,
                    *, names: tuple[str, str] = ('ir', 'rgb'),
                    image_sizes: Sequence[tuple[int, int] | None] = (None, None),
                    gates: QualityGates = DEFAULT_GATES, refine_stereo: bool = False,
                    reject_k: float = 3.0, flags: int = 0,
                    model: str | LensModel | None = None,
                    labels: Sequence[Sequence[str] | None] = (None, None)
                    ) -> CalibrationResults:
    """Mono calibration of one or two cameras and, with two, their extrinsics.

    ``first[i]`` and ``second[i]`` are detections of the same board pose (a synchronised
    pair); ``labels``: their file names (see :func:`calibrate_mono`); ``model``: the
    distortion model of both (None: chosen per camera). Returns the results with their
    gates (see :class:`QualityGates`); raises :class:`CalibrationError` only if a
    calibration cannot be computed at all.
    """
    if second is not None and len(second) != len(first):
        raise CalibrationError(
            f'expected as many second views as first views, got {len(second)} and'
            f' {len(first)}')
    mono = {names[0]: calibrate_mono(first, image_sizes[0], name=names[0], gates=gates,
                                     reject_k=reject_k, flags=flags, model=model,
                                     labels=labels[0])}
    stereo = None
    if second is not None:
        mono[names[1]] = calibrate_mono(second, image_sizes[1], name=names[1], gates=gates,
                                        reject_k=reject_k, flags=flags, model=model,
                                        labels=labels[1])
        pairs = list(zip(first, second, strict=True))
        stereo = calibrate_stereo(mono[names[0]], mono[names[1]], pairs,
                                  refine=refine_stereo, gates=gates, reject_k=reject_k)
    return CalibrationResults(mono, stereo, gates)
