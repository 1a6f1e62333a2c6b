"""Validity of the refined disparity on the half-resolution grid: the ordering
(left-right) test, OpenCV's speckle filter, the fill of invalid pixels and depth edges."""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereofas_ros.depth.config import MatcherConfig
from stereofas_ros.depth.scratch import Scratch, as_mask, const_array

_EDGE_PX = 4.0  # a larger disparity range over 3 x 3 half-resolution pixels is a depth edge
_KERNEL3 = np.ones((3, 3), np.uint8)


def filter_half(dh: np.ndarray, ok: np.ndarray, config: MatcherConfig, mirrored: bool,
                ws: Scratch) -> tuple[np.ndarray, np.ndarray]:
    """The validity filters after the refinement, on the half-resolution grid the disparity
    lives on: the ordering (left-right) test, the speckle filter, then invalid pixels take
    the mean of their valid 3 x 3 neighbours (0 if none) and depth edges become invalid.

    dh: (h, w) float32 disparity (full-resolution pixels), modified in place; ok: (h, w)
    bool. Returns (dh, valid), scratch arrays (or the ordering test's new array).
    """
    half = dh.shape
    # The temporaries reuse the refinement's (lf_hd, lf_b, lf_mean, lf_r2, lf_ainv, rb_test,
    # rb_t: free once it returned; never dh or ok), which keeps a frame's working set small.
    if config.lr_check >= 0:
        ok = _ordering_check(dh, ok, config.lr_check, mirrored,
                             reach=config.num_disparities + 2, spacing=2.0, ws=ws)
    invalid = np.logical_not(ok, out=ws('rb_test', half, bool))
    if config.speckle_window > 0:
        d16 = np.rint(cv2.multiply(dh, 16.0, dst=ws('lf_hd', half)), out=ws('lf_hd', half))
        d16 = cv2.copyTo(const_array(half, np.int16, -32768), as_mask(invalid),
                         d16.astype(np.int16))
        cv2.filterSpeckles(d16, -32768, max(config.speckle_window // 4, 1),
                           int(round(config.speckle_range * 16)))
        np.equal(d16, -32768, out=invalid)
        np.logical_not(invalid, out=ok)
    # invalid pixels: the mean of their valid 3 x 3 neighbours (0 if none)
    weight = ws('lf_mean', half)
    np.copyto(weight, ok)
    num = cv2.boxFilter(cv2.multiply(dh, weight, dst=ws('lf_hd', half)), -1, (3, 3),
                        dst=ws('lf_b', half), normalize=False)
    den = cv2.boxFilter(weight, -1, (3, 3), dst=weight, normalize=False)
    fill = cv2.divide(num, cv2.max(den, 1e-3, dst=den), dst=num)
    cv2.copyTo(fill, as_mask(invalid), dh)
    # Depth edges: where the disparity jumps by more than _EDGE_PX across a 3 x 3
    # neighbourhood, the refinement's windows straddle two surfaces and the up-sampling
    # would blend them: invalid.
    rng = cv2.subtract(cv2.dilate(dh, _KERNEL3, dst=ws('lf_hd', half)),
                       cv2.erode(dh, _KERNEL3, dst=ws('lf_b', half)), dst=ws('lf_hd', half))
    ok &= np.less_equal(rng, np.float32(_EDGE_PX), out=invalid)
    return dh, ok


def _ordering_check(d: np.ndarray, valid: np.ndarray, tol: float, mirrored: bool = False,
                    reach: float | None = None, spacing: float = 1.0,
                    ws: Scratch | None = None) -> np.ndarray:
    """Left-right consistency as an ordering test along rows (True = consistent).

    Scene pixel u maps to reference column c = u - d. For surfaces seen by both views the
    columns increase with u; where a pixel's column is claimed again by a pixel to its right
    (c' < c - tol for some u' > u), that right pixel is nearer and this one is hidden from
    the other view (projector shadow) or mismatched. ``mirrored``: the other view is on the
    left (negative baseline): the test runs from the left and the right pixel loses.
    ``reach`` (px): only pixels up to this far away can fail the test (it needs
    ``|u' - u| < |d' - d|``, so the span of the valid disparities will do); None = the row.
    ``spacing``: the grid's column spacing in pixels (2 on the half-resolution grid).
    ``ws``: scratch arrays for the temporaries (the result is always a new array).
    """
    ws = ws or Scratch()
    h, w = d.shape
    col = np.subtract(np.arange(w, dtype=np.float32)[None, :] * np.float32(spacing), d,
                      out=ws('lf_r2', (h, w)))  # (free: see filter_half)
    if mirrored:  # c' > c + tol for some u' < u: the same test on the mirrored, negated row
        col = np.negative(col[:, ::-1], out=ws('oc_colm', (h, w)))
        flipped = ws('oc_valid', (h, w), bool)
        np.copyto(flipped, valid[:, ::-1])
        valid = flipped
    invalid = np.logical_not(valid, out=ws('oc_inv', (h, w), bool))
    cv2.copyTo(const_array((h, w), np.float32, np.inf), as_mask(invalid), col)
    cells = w if reach is None else min(w, int(math.ceil(reach / spacing)))
    span = 1
    while span < cells:
        span *= 2
    # a[:, j] = min(col[:, j + 1 : j + 1 + k]) after the doubling steps k = 1, 2, 4, ...
    # (only columns j <= w + span - 2 k are exact after step k; j < w are used)
    a = ws('oc_a', (h, w + span))
    a[:, :w - 1] = col[:, 1:]
    a[:, w - 1:] = np.inf
    b = ws('oc_b', (h, w + span))
    k = 1
    while k < span:
        n = w + span - k
        cv2.min(a[:, :n], a[:, k:k + n], dst=b[:, :n])
        a, b = b, a
        k *= 2
    bound = cv2.add(a[:, :w], float(tol), dst=ws('lf_ainv', (h, w)))
    out = np.less_equal(col, bound, out=ws('oc_out', (h, w), bool))
    out &= valid
    return np.ascontiguousarray(out[:, ::-1]) if mirrored else out.copy()
