"""The refinement of the coarse disparity, band by band: slanted-plane propagation and a
Lucas-Kanade step at the coarse resolution, then 1-D Lucas-Kanade steps along rows with a
per-pixel warp of the reference at half and full resolution, and the per-pixel validity
tests that come with them (residual, convergence, texture, range)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from stereofas_ros.depth.bands import half_rows
from stereofas_ros.depth.config import MatcherConfig
from stereofas_ros.depth.prefilter import NORM_EPS, PreparedImage, gauss
from stereofas_ros.depth.scratch import Scratch, as_mask, thread_scratch
from stereofas_ros.depth.warp import SubWarper, Warper
from stereofas_ros.errors import ImageFormatError

_MAX_STEP_PX = 2.0  # refinement may move a seed this far before the pixel is rejected
_PROP = (4,)  # propagation distances (px) on a quarter-resolution coarse grid
_STEPS = 'IV'  # full-resolution refinement steps (see _lk_full)
_HALF_STEPS = 'I'  # half-resolution steps after a quarter-resolution search
_GUARD_PX = 0.5  # the final step smooths only where that moves d by less than this (px)
_MEAN_SCALE = 1.2  # the final step's mean of d: window sigma / the refinement's


# A 5-tap derivative along rows: exact at low frequencies, least-squares fitted to i w over
# |w| <= 0.7 pi, so that its response is 0.92-1.12 of the true derivative up to w = 2 rad/px
# (a central difference's: sin(w) / w, 0.66 at w = 1.5, 0.45 at 2).
_DERIV5 = np.array([[0.17961, -0.85921, 0.0, 0.85921, -0.17961]], np.float32)
_ONE = np.ones((1, 1), np.float32)


def row_derivative(img: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The derivative along rows of ``img`` (per px) into ``out``, a 5-tap filter.

    A central difference underestimates the derivative of the fine speckle (by sin(w) / w,
    about 0.65 at its typical w ~ 1.5 rad / px): a Gauss-Newton step with it overshoots by
    ~1.5x, and two steps leave a third of the seed's error, oscillating about the match
    (matching the reference image against itself: 0.011 px of bias left from StereoBM's
    seed, under 0.0001 px with this filter)."""
    return cv2.sepFilter2D(img, cv2.CV_32F, _DERIV5, _ONE, dst=out)


def _sq_cost(warper: SubWarper, target: np.ndarray, d: np.ndarray, sigma: float,
             ws: Scratch, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(windowed squared residual, the warp) of disparity d, in scratch arrays ``name*``."""
    rw = warper.warp(d, ws, name + '_w')
    r = cv2.subtract(rw, target, dst=ws(name + '_r', d.shape))
    return gauss(cv2.multiply(r, r, dst=r), sigma, dst=ws(name + '_c', d.shape)), rw


def _shift_cols(src: np.ndarray, k: int, out: np.ndarray) -> np.ndarray:
    """np.roll(src, k, axis=1) into ``out``."""
    out[:, k:] = src[:, :-k]
    out[:, :k] = src[:, -k:]
    return out


def _propagate(warper: SubWarper, target: np.ndarray, d: np.ndarray, sigma: float,
               steps: Sequence[int], ws: Scratch) -> tuple[np.ndarray, np.ndarray]:
    """Slanted-plane propagation along rows: each pixel tries its left and right
    neighbours' planes at distance k and keeps the one with the lowest windowed SSD.
    Returns the disparity and its warp (the warp is per pixel, so it is assembled from the
    candidates' warps as the disparity is)."""
    shape = d.shape
    if not steps:
        return d, warper.warp(d, ws, 'pr0_w')
    cost, rw = _sq_cost(warper, target, d, sigma, ws, 'pr0')
    better = ws('pr_better', shape, np.uint8)
    for j, k in enumerate(steps):
        gx = cv2.Sobel(d, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, dst=ws('pr_gx', shape))
        gx = np.clip(gx, -1.0, 1.0, out=gx)
        best = ws(f'pr_best{j % 2}', shape)
        np.copyto(best, d)
        for dx in (k, -k):
            cand = _shift_cols(cv2.scaleAdd(gx, float(dx), d, dst=ws('pr_t', shape)), dx,
                               ws('pr_cand', shape))
            c, cw = _sq_cost(warper, target, cand, sigma, ws, 'pr1')
            cv2.compare(c, cost, cv2.CMP_LT, dst=better)
            cv2.copyTo(cand, better, best)
            cv2.copyTo(c, better, cost)
            cv2.copyTo(cw, better, rw)
        d = best
    return d, rw


def _lk_half(warper: SubWarper, target: np.ndarray, d: np.ndarray, rw: np.ndarray,
             sigma: float, ws: Scratch) -> np.ndarray:
    """One 1-D Lucas-Kanade step along rows at half resolution (the windowed Gauss-Newton
    increment, clipped to +-1 px). rw: the warp of d."""
    shape = d.shape
    r = cv2.subtract(rw, target, dst=ws('lh_r', shape))
    g = cv2.Sobel(rw, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, dst=ws('lh_g', shape))
    a = gauss(cv2.multiply(g, g, dst=ws('lh_t', shape)), sigma, dst=ws('lh_a', shape))
    a_inv = np.reciprocal(np.maximum(a, np.float32(1e-6), out=a), out=a)
    b = gauss(cv2.multiply(g, r, dst=r), sigma, dst=ws('lh_t', shape))
    b = np.clip(cv2.multiply(b, a_inv, dst=b), -1.0, 1.0, out=b)
    return cv2.add(d, b, dst=ws('lh_d', shape))


def _lk_full(warper: SubWarper, target: np.ndarray, dh: np.ndarray, steps: str,
             sigma_h: float, ws: Scratch) -> tuple[np.ndarray, np.ndarray]:
    """Full-resolution 1-D Lucas-Kanade along rows with a per-pixel warp of the reference.

    The disparity field lives on the half-resolution grid (``dh``, in full-resolution
    pixels) and is up-sampled (pyrUp) for the warp; residuals and gradients are per
    full-resolution pixel, and their windowed sums are taken on the half-resolution grid: a
    pyrDown (a Gaussian of sigma 1 px) then a Gaussian of ``sigma_h`` half-resolution px.
    The window is wide enough that these sums are band-limited far below that grid's
    Nyquist frequency, so little is lost, at a quarter of the cost. 'I' steps add the
    windowed Gauss-Newton increment (clipped to +-1 px); a 'V' step adds it to the windowed
    mean of d instead (the estimate of a window's disparity rather than a per-pixel one)
    where that differs from the plain increment by less than _GUARD_PX (so depth edges,
    where the mean mixes two surfaces, are not smoothed). The normal matrix (the windowed
    squared gradient) is the first step's: the later steps move d by a fraction of a pixel,
    which changes the gradients but hardly their windowed energy. Returns the
    half-resolution disparity and the windowed squared residual of the last warp (scratch
    arrays).
    """
    h, w = target.shape
    full, half = (h, w), dh.shape
    r2 = a_inv = None
    for i, step in enumerate(steps):
        rw = warper.warp_half(dh, ws, 'lf_w', 'pf_v')
        r = cv2.subtract(rw, target, dst=ws('pf_x', full))  # see prefilter_into: free
        hd = ws('lf_hd', half)
        if i == len(steps) - 1:  # the residual, for validity
            r2 = gauss(cv2.pyrDown(cv2.multiply(r, r, dst=ws('pf_t', full)), dst=hd),
                       sigma_h, dst=ws('lf_r2', half))
        g = row_derivative(rw, ws('pf_n', full))
        if a_inv is None:
            a = gauss(cv2.pyrDown(cv2.multiply(g, g, dst=rw), dst=hd), sigma_h,
                      dst=ws('lf_ainv', half))
            a_inv = np.reciprocal(np.maximum(a, np.float32(1e-6), out=a), out=a)
        b = gauss(cv2.pyrDown(cv2.multiply(g, r, dst=r), dst=hd), sigma_h,
                  dst=ws('lf_b', half))
        b = cv2.multiply(b, a_inv, dst=b)
        inc = cv2.add(dh, np.clip(b, -1.0, 1.0, out=hd), dst=ws(f'lf_inc{i % 2}', half))
        if step == 'V':
            smooth = cv2.add(gauss(dh, _MEAN_SCALE * sigma_h, dst=ws('lf_mean', half)), b,
                             dst=b)
            keep = cv2.compare(cv2.absdiff(smooth, inc, dst=hd), _GUARD_PX, cv2.CMP_LT,
                               dst=ws('lf_keep', half, np.uint8))
            cv2.copyTo(smooth, keep, inc)
        dh = inc
    if r2 is None:
        raise ImageFormatError(f'expected refinement steps, got {steps!r}')
    return dh, r2


def refine_band(left_norm: np.ndarray, lh: np.ndarray, lc: np.ndarray, dc: np.ndarray,
                ok: np.ndarray, var_h: np.ndarray, right: PreparedImage,
                config: MatcherConfig, level: int, rows: slice, limits: tuple[float, float]
                ) -> tuple[np.ndarray, np.ndarray]:
    """Refine the coarse disparity of rows ``rows`` (start a multiple of 2 ** level) of the
    left image. lh, var_h: whole level-1 fields; lc, dc, ok: the whole coarse ones. Returns
    the disparity (in full-resolution pixels) and its validity on the half-resolution grid
    of those rows, as scratch arrays of the calling thread. ``limits``: the range of valid
    disparities (px)."""
    ws = thread_scratch()
    h_rows, c_rows = half_rows(rows), half_rows(rows, level)
    ln = left_norm[rows]
    lc, dc = lc[c_rows], dc[c_rows]
    coarse = dc.shape
    ok_band = ws('rb_okc', coarse, bool)
    np.copyto(ok_band, ok[c_rows])
    ok = ok_band
    sigma = config.block_size / 4.4
    sigma_h = math.sqrt(max(sigma * sigma - 1.0, 0.25)) / 2.0
    if config.subpixel:
        warper = SubWarper(right.half if level == 1 else _quarter(right), c_rows, coarse)
        scale = max(1, int(round(coarse[1] / 320)))  # distances grow with the image
        # Propagation after a quarter-resolution search only: its wide block errs near
        # depth edges, which neighbours' planes mend; on the half-resolution grid a
        # neighbour 4 px (8 full px) off is across the outline of a small face as often
        # (live skin at 1.0 m, the worst of frames 0-33: 98.0 % within 1 % with it, 99.5 %
        # without).
        prop = tuple(k * scale for k in _PROP) if level == 2 else ()
        dc, rw = _propagate(warper, lc, dc, 0.6 * sigma, prop, ws)
        dc = _lk_half(warper, lc, dc, rw, 0.6 * sigma, ws)
    dc = cv2.multiply(dc, 2.0, dst=ws('rb_dc', coarse))  # in level-(level - 1) pixels
    if level == 2:  # steps at half resolution, then on the half-resolution grid
        lh = lh[h_rows]
        if config.subpixel:
            dc, _ = _lk_full(SubWarper(right.half, h_rows, lh.shape), lh, dc,
                             _HALF_STEPS, sigma_h, ws)
        half = lh.shape
        dc = cv2.pyrUp(cv2.multiply(dc, 2.0, dst=ws('rb_dc', coarse)),
                       dstsize=(half[1], half[0]), dst=ws('rb_dh', half))
        ok_h = ws('rb_ok', half, bool)
        cv2.resize(as_mask(ok), (half[1], half[0]), dst=as_mask(ok_h),
                   interpolation=cv2.INTER_NEAREST)
        ok = ok_h
    dh0, half = dc, dc.shape  # full-resolution pixels on the half-resolution grid
    test = ws('rb_test', half, bool)
    if config.subpixel:
        full_warper = SubWarper(right.full, rows, ln.shape)
        dh, r2 = _lk_full(full_warper, ln, dh0, _STEPS, sigma_h, ws)
        ok &= np.less(r2, np.float32(config.max_residual), out=test)
        ok &= np.less(cv2.absdiff(dh, dh0, dst=ws('rb_t', half)), np.float32(_MAX_STEP_PX),
                      out=test)
    else:
        dh = dh0
    tex = config.texture_threshold ** 2 + (NORM_EPS if config.prefilter != 'none' else 0.0)
    ok &= np.greater(var_h[h_rows], np.float32(tex), out=test)
    ok &= np.greater_equal(dh, np.float32(limits[0]), out=test)
    ok &= np.less_equal(dh, np.float32(limits[1]), out=test)  # and rejects NaN
    return dh, ok


def _quarter(right: PreparedImage) -> Warper:
    """The quarter-resolution warper of a reference prepared for a quarter search."""
    if right.quarter is None:
        raise ImageFormatError('expected a reference prepared at quarter resolution, got none')
    return right.quarter
