"""Face-in-view, distance and exposure hints for the operator, from the newest frames.

They come from ``stereofas_ros.quality.frame_quality`` of the aligned frame (face box,
sharpness, exposure, distance inside the box) when that package is there, read through the
small adapter below (imported lazily: the console works without it); without it (or when
it refuses a frame) from simple figures computed here: the mean brightness and
the share of saturated pixels (of RGB, else IR), and the median depth in the image centre."""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from stereofas_ros.console.views import to_gray8
from stereofas_ros.errors import StereofasError

DISTANCE_RANGE_M = (0.3, 1.0)  # the module's working range; outside: a hint
DARK, BRIGHT = 50.0, 200.0  # mean grey level (0-255) below / above: under / over exposed
SATURATED_SHARE = 0.05  # share of pixels at 250+ above which the image is over exposed


def _quality_function() -> Callable[..., Any] | None:
    try:
        module = importlib.import_module('stereofas_ros.quality')
    except ImportError:
        return None
    return getattr(module, 'frame_quality', None)


def _finite(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def from_quality(q: Any, fallback: dict[str, Any] | None = None) -> dict[str, Any]:
    """A ``quality.FrameQuality`` (figures inside the face box, NaN without one: box,
    sharpness, rgb_mean / ir_mean as fractions of full scale, rgb_clipped, ir_saturated,
    ir_dark, distance_m) as the page's hints; ``fallback`` (the simple hints) fills what
    it lacks when no face was found."""
    rgb_mean, clipped = _finite(q.rgb_mean), _finite(q.rgb_clipped)
    exposure = None if rgb_mean is None else _exposure_label(
        rgb_mean * 255.0, clipped or 0.0)
    hints: dict[str, Any] = {'source': 'quality', 'face': q.box is not None,
             'distance_m': _finite(q.distance_m), 'sharpness': _finite(q.sharpness),
             'exposure': exposure}
    for key in ('distance_m', 'exposure'):
        if hints[key] is None and fallback is not None:
            hints[key] = fallback.get(key)
    out = _with_messages(hints)
    if (_finite(q.ir_saturated) or 0.0) > SATURATED_SHARE:
        out['messages'] = [*out['messages'], 'IR saturated on the face']
    return out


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


def frame_hints(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The hints of the newest images (topic -> pixels; any may be missing): the quality
    figures of the aligned frame when the quality package is there, else the simple ones."""
    rgbi, depth = arrays.get('aligned/rgbi/image_raw'), arrays.get('aligned/depth/image_raw')
    raw_depth = arrays.get('depth/image_raw')
    simple = simple_hints(arrays.get('rgb/image_raw'), arrays.get('ir/image_raw'),
                          raw_depth if raw_depth is not None else depth)
    quality = _quality_function()
    if quality is None or rgbi is None or depth is None or depth.shape != rgbi.shape[:2]:
        return simple
    try:
        q = quality(np.ascontiguousarray(rgbi[..., :3]), np.ascontiguousarray(rgbi[..., 3]),
                    depth)
    except StereofasError:
        return simple
    return from_quality(q, simple)
