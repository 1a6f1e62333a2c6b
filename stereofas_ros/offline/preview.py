"""``stereofas preview``: one frame of a session as a contact sheet (RGB, IR, depth before
and after alignment, depth edges over RGB)."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.contract import (
    IR_BITS,
)
from stereofas_ros.errors import StereofasError
from stereofas_ros.files import check_new_output
from stereofas_ros.offline.calibration import read_extrinsics_topic, resolve_calibration
from stereofas_ros.offline.export import write_private
from stereofas_ros.offline.frame_processor import FrameProcessor, FrameResult, encode_png
from stereofas_ros.offline.params import choose_params
from stereofas_ros.offline.reading import iter_frames, open_bag
from stereofas_ros.offline.report import Report

LABEL_H = 32  # px, the label strip above each preview panel


PANELS = ('RGB', 'IR (before alignment)', 'depth (before alignment)', 'IR (aligned to RGB)',
          'depth (aligned to RGB)', 'depth edges over RGB')


def depth_range_mm(*depths: np.ndarray) -> tuple[int, int]:
    """A robust colour range (0.2 / 99.8 percentiles of the valid depth, mm)."""
    vals = np.concatenate([d[d > 0].ravel() for d in depths if d is not None] or [np.zeros(0)])
    if vals.size == 0:
        return 0, 1
    lo, hi = (int(v) for v in np.percentile(vals, [0.2, 99.8]))
    return lo, max(hi, lo + 1)


def colorize_depth(depth_mm: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """(H, W) uint16 mm -> (H, W, 3) uint8 RGB (turbo, near = red), invalid black."""
    x = (depth_mm.astype(np.float32) - lo) * (255.0 / (hi - lo))
    x = 255.0 - np.clip(x, 0, 255)
    bgr = cv2.applyColorMap(x.astype(np.uint8), cv2.COLORMAP_TURBO)
    bgr[depth_mm == 0] = 0
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def depth_edges(depth_mm: np.ndarray, min_jump_mm: float = 15.0, rel_jump: float = 0.03
                ) -> np.ndarray:
    """(H, W) bool: the near side of depth discontinuities (object outlines).

    Holes (no depth: projector shadows, out of range) first take the farthest depth within
    15 px, so an outline next to a shadow counts; a valid pixel is an edge where a 3x3
    neighbour is farther by more than ``max(min_jump_mm, rel_jump * depth)``.
    """
    valid = depth_mm > 0
    d = depth_mm.astype(np.float32)
    filled = d.copy()
    holes = ~valid
    filled[holes] = cv2.dilate(d, np.ones((31, 31), np.uint8))[holes]  # the far side
    holes = filled == 0
    k5 = np.ones((5, 5), np.uint8)
    for _ in range(64):
        if not holes.any():
            break
        grown = cv2.dilate(filled, k5)
        filled[holes] = grown[holes]
        holes = filled == 0
    far = cv2.dilate(filled, np.ones((3, 3), np.uint8))
    return valid & (far - d > np.maximum(min_jump_mm, rel_jump * d))


def _to_rgb8(img: np.ndarray) -> np.ndarray:
    if img.ndim == 3:
        return img[..., :3]
    if img.dtype == np.uint16:
        img = np.minimum(img >> (IR_BITS - 8), 255).astype(np.uint8) if img.max() < 1024 \
            else (img >> 8).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)


def _panel(img: np.ndarray, label: str, size: tuple[int, int],
           legend: tuple[int, int] | None = None) -> np.ndarray:
    """One labelled panel: (size[1] + LABEL_H, size[0], 3) uint8, the image centred."""
    w, h = size
    out = np.zeros((h + LABEL_H, w, 3), np.uint8)
    out[:LABEL_H] = (40, 40, 40)
    img = _to_rgb8(img)
    ih, iw = img.shape[:2]
    s = min(w / iw, h / ih)
    if s != 1.0:
        img = cv2.resize(img, (max(1, round(iw * s)), max(1, round(ih * s))),
                         interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_NEAREST)
        ih, iw = img.shape[:2]
    y0, x0 = LABEL_H + (h - ih) // 2, (w - iw) // 2
    out[y0:y0 + ih, x0:x0 + iw] = img
    cv2.putText(out, label, (8, LABEL_H - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                (255, 255, 255), 1, cv2.LINE_AA)
    if legend is not None:
        lo, hi = legend
        bar_h, bar_w = int(h * 0.6), 16
        bx, by = w - bar_w - 64, LABEL_H + (h - bar_h) // 2
        ramp = np.linspace(lo, hi, bar_h).astype(np.float32)[:, None].repeat(bar_w, 1)
        out[by:by + bar_h, bx:bx + bar_w] = colorize_depth(
            np.maximum(ramp, 1).astype(np.uint16), lo, hi)
        for text, y in ((f'{lo} mm', by + 10), (f'{hi} mm', by + bar_h)):
            cv2.putText(out, text, (bx + bar_w + 4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (255, 255, 255), 1, cv2.LINE_AA)
    return out


def preview_image(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """Figure 6 of the paper as one (2 (Hc + LABEL_H), 3 Wc, 3) uint8 RGB image: RGB, IR and
    depth before alignment; IR and depth after it; depth edges over the RGB image."""
    need = ('rgb', 'ir', 'depth', 'aligned_ir', 'aligned_depth')
    missing = [k for k in need if k not in arrays]
    if missing:
        raise StereofasError(f'expected rgb, ir, depth and aligned images for the preview,'
                             f' got none for {", ".join(missing)}')
    rgb = arrays['rgb']
    size = (rgb.shape[1], rgb.shape[0])
    lo, hi = depth_range_mm(arrays['depth'], arrays['aligned_depth'])
    edges = depth_edges(arrays['aligned_depth'])
    overlay = rgb.copy()
    overlay[cv2.dilate(edges.astype(np.uint8), np.ones((2, 2), np.uint8)) > 0] = (0, 255, 0)
    panels = [
        _panel(rgb, PANELS[0], size),
        _panel(arrays['ir'], PANELS[1], size),
        _panel(colorize_depth(arrays['depth'], lo, hi), PANELS[2], size, (lo, hi)),
        _panel(arrays['aligned_ir'], PANELS[3], size),
        _panel(colorize_depth(arrays['aligned_depth'], lo, hi), PANELS[4], size, (lo, hi)),
        _panel(overlay, PANELS[5], size),
    ]
    return np.vstack([np.hstack(panels[:3]), np.hstack(panels[3:])])


def preview_bag(bag_path: str | os.PathLike[str], out_png: str | os.PathLike[str], *,
                frame: int | None = None, calibration_dir: str | os.PathLike[str] | None = None,
                params_file: str | os.PathLike[str] | None = None, recompute: bool = False,
                namespace: str | None = None, force: bool = False
                ) -> tuple[Path, FrameResult, Report]:
    """Write the preview of frame ``frame`` (0-based; None: the first frame with everything
    the preview shows) as a PNG (0600; it shows a face). Refuses an existing file unless
    ``force`` (then replaced atomically)."""
    out = check_new_output(out_png, force)
    if frame is not None and frame < 0:
        raise StereofasError(f'expected --frame >= 0, got {frame}')
    t0 = time.perf_counter()
    opened = open_bag(bag_path, namespace)
    try:
        session = opened.session
        recompute = recompute or calibration_dir is not None or params_file is not None
        params, params_source, params_notes = choose_params(session, params_file)
        cal = resolve_calibration(session.folder, calibration_dir,
                                  read_extrinsics_topic(opened.bag, opened.topics))
        report = Report(notes=session.notes + cal.notes + params_notes,
                        calibration=cal.source, params=params_source)
        proc = FrameProcessor(cal, params, recompute)
        result = None
        seen = 0
        for f in iter_frames(opened, include_derived=True):
            seen += 1
            if frame is not None and f.index != frame:
                continue
            res = proc.run(f, 'arrays')
            if frame is not None or all(k in res.arrays for k in (
                    'rgb', 'ir', 'depth', 'aligned_ir', 'aligned_depth')):
                result = res
                break
        if result is None:
            if frame is not None:
                raise StereofasError(f'expected --frame in [0, {seen - 1}] for {opened.path},'
                                     f' got {frame}')
            raise StereofasError(f'expected a frame with rgb, ir and depth (or speckle) in'
                                 f' {opened.path}, got none among {seen} frames')
        img = preview_image(result.arrays)
        report.notes += opened.bag.problems  # chunks that failed their CRC, skipped
        if result.problems:
            report.problems += result.problems
    finally:
        opened.close()
    if out.parent and not out.parent.is_dir():
        out.parent.mkdir(parents=True, exist_ok=True)
    write_private(out, encode_png(img, color=True), overwrite=force)
    report.add(result)
    report.finish(t0)
    return out, result, report
