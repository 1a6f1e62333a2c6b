"""Face-in-view, distance and exposure hints for the operator, from the newest frames.

They come from ``stereofas_ros.quality.frame_quality`` (face box, sharpness, exposure,
distance) when that package is installed, read through the small adapter below; without it
(or when it fails on a frame) from simple figures computed here: the mean brightness and
the share of saturated pixels (of RGB, else IR), and the median depth in the image centre."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np

from stereofas_ros.console.views import to_gray8

DISTANCE_RANGE_M = (0.3, 1.0)  # the module's working range; outside: a hint
DARK, BRIGHT = 50.0, 200.0  # mean grey level (0-255) below / above: under / over exposed
SATURATED_SHARE = 0.05  # share of pixels at 250+ above which the image is over exposed


def _quality_function() -> Callable[..., Any] | None:
    try:
        module = importlib.import_module('stereofas_ros.quality')
    except ImportError:
        return None
    return getattr(module, 'frame_quality', None)


def _first(obj: Any, *names: str) -> Any:
    for n in names:
        value = getattr(obj, n, None)
        if value is not None:
            return value
    return None


def _number(value: Any) -> float | None:
    try:
        return None if value is None else float(value)
    except (TypeError, ValueError):
        return None


def from_quality(q: Any) -> dict[str, Any]:
    """A FrameQuality (face box, sharpness, exposure, distance) as the page's hints."""
    box = _first(q, 'face_box', 'face', 'box')
    exposure = _first(q, 'exposure', 'exposure_hint')
    distance = _number(_first(q, 'distance_m', 'distance'))
    if distance is not None and distance > 20:  # given in mm
        distance /= 1000.0
    exposure_text = exposure if isinstance(exposure, str) else \
        _first(exposure, 'label', 'hint', 'name')
    mean = _number(_first(exposure, 'mean', 'mean_level')) if exposure is not None else None
    hints = {'source': 'quality', 'face': box is not None,
             'distance_m': distance, 'sharpness': _number(_first(q, 'sharpness')),
             'exposure': str(exposure_text) if exposure_text is not None
             else _exposure_label(mean)}
    return _with_messages(hints)


def _exposure_label(mean: float | None, saturated: float = 0.0) -> str | None:
    if mean is None:
        return None
    if mean < DARK:
        return 'dark'
    if mean > BRIGHT or saturated > SATURATED_SHARE:
        return 'bright'
    return 'ok'


def simple_hints(rgb: np.ndarray | None, ir: np.ndarray | None,
                 depth_mm: np.ndarray | None) -> dict[str, Any]:
    """The hints without the quality package (face unknown)."""
    # exposure of the colour camera (the flood-lit IR image is dim by design), else of IR
    grey = rgb.mean(axis=2) if rgb is not None else (to_gray8(ir) if ir is not None else None)
    label = None
    mean = None
    if grey is not None:
        g = np.asarray(grey, np.float32)
        mean = float(g.mean())
        label = _exposure_label(mean, float((g >= 250).mean()))
    distance = None
    if depth_mm is not None:
        h, w = depth_mm.shape[:2]
        centre = depth_mm[h // 3:2 * h // 3, w // 3:2 * w // 3]
        valid = centre[centre > 0]
        distance = float(np.median(valid)) / 1000.0 if valid.size else None
    return _with_messages({'source': 'simple', 'face': None, 'distance_m': distance,
                           'sharpness': None, 'exposure': label,
                           'brightness': mean})


def _with_messages(h: dict[str, Any]) -> dict[str, Any]:
    msgs = []
    if h['face'] is False:
        msgs.append('no face in view')
    d = h['distance_m']
    if d is None:
        msgs.append('no depth in the image centre')
    elif d < DISTANCE_RANGE_M[0]:
        msgs.append(f'too close ({d:.2f} m): step back')
    elif d > DISTANCE_RANGE_M[1]:
        msgs.append(f'too far ({d:.2f} m): come closer')
    if h['exposure'] in ('dark', 'under'):
        msgs.append('image too dark')
    elif h['exposure'] in ('bright', 'over'):
        msgs.append('image too bright')
    h['messages'] = msgs
    return h


def frame_hints(rgb: np.ndarray | None, ir: np.ndarray | None,
                depth_mm: np.ndarray | None) -> dict[str, Any]:
    """The hints of one capture (any image may be missing)."""
    quality = _quality_function()
    if quality is not None and rgb is not None and ir is not None and depth_mm is not None:
        try:
            return from_quality(quality(rgb, ir, depth_mm))
        except Exception:  # noqa: BLE001 - an API mismatch falls back to the simple hints
            pass
    return simple_hints(rgb, ir, depth_mm)
