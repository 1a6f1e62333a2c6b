"""The calibration report image: per camera, the distortion model and the parameters'
standard deviations (uncertain ones in red), the per-view errors and the coverage of the
image by the detected points."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.calibration.lens_model import UNCERTAIN_FRACTION
from stereofas_ros.calibration.quality import QualityGates
from stereofas_ros.calibration.results import CalibrationResults, MonoResult
from stereofas_ros.errors import CalibrationError
from stereofas_ros.files import atomic_write_bytes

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
          f' {len(m.not_found)} without board', (10, 40))
    held = m.model.held_out_px.get(m.model.model.value, float('nan'))
    how = 'forced' if m.model.forced else 'chosen by the held-out error'
    line = f'distortion model {m.model.model.value} ({how}, held-out {held:.3f} px)'
    if m.warnings:
        names = ', '.join(w.split(' ', 1)[0] for w in m.warnings)
        line += f'; std > {UNCERTAIN_FRACTION:.0%} of value: {names}'
    _text(img, line, (10, 56), 0.36, _REJECTED if m.warnings else _INK)
    _text(img, 'std ' + ' '.join(f'{k} {v:.2g}' for k, v in m.std.items()), (10, 70), 0.34)
    x0, y0, x1, y1 = 50, 80, PANEL_W - 15, PANEL_H - 40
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


def _hsv_to_bgr(h: int, s: int, v: int) -> tuple[int, int, int]:
    """OpenCV's 8-bit HSV (h in [0, 180)) as a BGR colour."""
    b, g, r = cv2.cvtColor(np.array([[[h, s, v]]], np.uint8), cv2.COLOR_HSV2BGR)[0, 0]
    return int(b), int(g), int(r)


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
        colour = _REJECTED if i in rejected else _hsv_to_bgr(hue, 220, 190)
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
