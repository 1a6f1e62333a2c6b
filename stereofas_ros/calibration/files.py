"""A calibration folder: ``<name>.yaml`` per camera, ``extrinsics.yaml``, ``summary.yaml``
(the RMS and views of the calibration in the folder) and ``report.png``.

:func:`write_calibration`: a failed or worse calibration never replaces a good one
(:func:`calibration_problems` says why it would refuse); every file replaced is kept as
``<file>.bak``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import yaml

from stereofas_ros.calibration.lens_model import UNCERTAIN_FRACTION
from stereofas_ros.calibration.report import render_report
from stereofas_ros.calibration.results import CalibrationResults
from stereofas_ros.camera import save_camera_model, save_extrinsics
from stereofas_ros.errors import CalibrationError
from stereofas_ros.files import atomic_write_bytes, atomic_write_text

SUMMARY_FILE = 'summary.yaml'
EXTRINSICS_FILE = 'extrinsics.yaml'
REPORT_FILE = 'report.png'
WORSE_RATIO = 1.2  # a new RMS above 1.2 x the recorded one is "worse" (see write_calibration)


def read_summary(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The ``summary.yaml`` of a calibration folder ({} if there is none or it is unreadable)."""
    p = Path(out_dir) / SUMMARY_FILE
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError):
        return {}
    return data if isinstance(data, dict) else {}


def summary_dict(results: CalibrationResults) -> dict[str, Any]:
    """``<name>: {rms, views, ...}`` per camera and ``stereo: {rms, pairs, ...}``.

    Per camera also ``model`` (the distortion model chosen, why, the held-out errors),
    ``std`` (each estimated parameter's standard deviation), ``warnings`` (parameters whose
    std is above ``uncertainty_warning_fraction`` of their value) and ``skipped`` (each
    image without a board, by name, with the detector's reason).
    """
    out: dict[str, Any] = {}
    for name, m in results.mono.items():
        out[name] = {'rms': round(m.rms, 6), 'views': m.views, 'rejected': len(m.rejected),
                     'coverage': round(m.coverage, 4), 'width': m.camera.width,
                     'height': m.camera.height, 'passed_gates': m.passed_gates}
        out[name]['model'] = m.model.as_dict()
        out[name]['std'] = {k: float(f'{v:.4g}') for k, v in m.std.items()}
        out[name]['uncertainty_warning_fraction'] = UNCERTAIN_FRACTION
        out[name]['warnings'] = list(m.warnings)
        out[name]['skipped'] = dict(m.skipped)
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
