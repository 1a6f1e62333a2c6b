"""Depth <-> disparity: the monocular speckle formula against the reference at z0, the
binocular one, and metres to the published uint16 millimetres.

Monocular (DESIGN.md): a dot seen at column ``u_ref`` in the reference image (a wall at
``z0``) appears at ``u = u_ref + d`` in the scene, ``d = f b (1/z - 1/z0)``, so
``z = z0 / (1 + z0 d / (f b))``; ``d > 0`` is nearer than z0. Binocular:
``z = f B / (d + doffs)``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereofas_ros.depth.scratch import const_array
from stereofas_ros.errors import ConfigError, ImageFormatError


def depth_from_disparity(d: np.ndarray | float, fx: float, baseline_m: float, z0_m: float, *,
                         scale: float = 1.0, out: np.ndarray | None = None) -> np.ndarray:
    """Monocular speckle depth: ``z = z0 / (1 + z0 d / (f b))``.

    d: disparity in pixels (any shape, float; NaN = invalid). Returns float64 metres of the
    same shape (times ``scale``: 1000 gives millimetres), 0 where d is NaN/inf or the formula
    gives no positive finite depth.

    out: a float32 array of the shape of d, itself a float32 array: the depth is computed in
    float32 into ``out`` and returned, as ``z0 scale / (d (z0 / (f b)) + 1)`` with OpenCV (a
    fused multiply-add and a division per pixel, 0 where not positive and finite): the
    matcher's per-frame path, which a float64 round trip would slow down.
    """
    check_geometry(fx, baseline_m, z0_m)
    if out is not None:
        return _depth_float32(d, fx * baseline_m, z0_m, scale, out)
    d = np.asarray(d, dtype=np.float64)
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        z = z0_m * scale / (1.0 + z0_m * d / (fx * baseline_m))
    return np.where(np.isfinite(z) & (z > 0.0), z, 0.0)


def _depth_float32(d: np.ndarray | float, fb: float, z0_m: float, scale: float,
                   out: np.ndarray) -> np.ndarray:
    """The float32 path of :func:`depth_from_disparity` (fb = f b)."""
    if not (isinstance(d, np.ndarray) and d.dtype == np.float32 and out.dtype == np.float32
            and out.shape == d.shape):
        got = f'{d.dtype} {d.shape}' if isinstance(d, np.ndarray) else type(d).__name__
        raise ImageFormatError(
            f'expected a float32 disparity and a float32 out of its shape, got {got} and'
            f' {out.dtype} {out.shape}'
        )
    t = cv2.scaleAdd(d, z0_m / fb, const_array(d.shape, np.float32, 1.0), dst=out)
    z = cv2.divide(z0_m * scale, t, dst=t)
    np.copyto(z, np.float32(0.0), where=~((z > 0.0) & (z < np.inf)))
    return z


def disparity_from_depth(z_m: np.ndarray | float, fx: float, baseline_m: float, z0_m: float
                         ) -> np.ndarray:
    """Inverse of :func:`depth_from_disparity`: ``d = f b (1/z - 1/z0)`` (pixels).

    z_m: metres (0 / NaN = invalid). Returns float64 pixels, NaN where z is invalid.
    """
    check_geometry(fx, baseline_m, z0_m)
    z = np.asarray(z_m, dtype=np.float64)
    with np.errstate(divide='ignore', invalid='ignore'):
        d = fx * baseline_m * (1.0 / z - 1.0 / z0_m)
    return np.where(np.isfinite(z) & (z > 0.0), d, np.nan)


def depth_from_disparity_binocular(d: np.ndarray | float, fx: float, baseline_m: float,
                                   doffs: float = 0.0) -> np.ndarray:
    """Binocular depth ``z = f B / (d + doffs)``; doffs = cx_right - cx_left (pixels).

    Returns float64 metres, 0 where d is NaN or ``d + doffs <= 0``.
    """
    _check_focal_baseline(fx, baseline_m)
    d = np.asarray(d, dtype=np.float64) + float(doffs)
    with np.errstate(divide='ignore', invalid='ignore'):
        z = fx * abs(baseline_m) / d
    return np.where(np.isfinite(z) & (d > 0.0), z, 0.0)


def depth_to_mm(depth_m: np.ndarray, min_depth_m: float = 0.0,
                max_depth_m: float = math.inf) -> np.ndarray:
    """Metres to (H, W) uint16 millimetres, 0 = invalid (REP 118): outside
    [min_depth_m, max_depth_m], non-finite or not representable."""
    z = np.asarray(depth_m, dtype=np.float64)
    ok = np.isfinite(z) & (z > 0.0) & (z >= min_depth_m) & (z <= max_depth_m)
    mm = np.rint(np.where(ok, z, 0.0) * 1000.0)
    return np.where(mm <= 65535.0, mm, 0.0).astype(np.uint16)


def check_geometry(fx: float, baseline_m: float, z0_m: float) -> None:
    """Raise :class:`ConfigError` unless fx > 0, the baseline is non-zero and z0 > 0 (all
    finite)."""
    _check_focal_baseline(fx, baseline_m)
    if not (math.isfinite(z0_m) and z0_m > 0.0):
        raise ConfigError(f'expected a positive z0, got {z0_m}')


def _check_focal_baseline(fx: float, baseline_m: float) -> None:
    if not (math.isfinite(fx) and fx > 0.0):
        raise ConfigError(f'expected a positive focal length fx, got {fx}')
    if not (math.isfinite(baseline_m) and baseline_m != 0.0):
        raise ConfigError(f'expected a finite non-zero baseline, got {baseline_m}')
