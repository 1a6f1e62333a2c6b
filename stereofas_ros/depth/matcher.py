"""Depth from the laser speckle image: monocular (against the reference at z0), binocular
(two rectified IR views), and depth calibration of the projector.

Pure numpy + OpenCV: no rclpy, no ``*_msgs``.

Conventions (DESIGN.md). Monocular: a dot seen at column ``u_ref`` in the reference image
(a wall at ``z0``) appears at ``u = u_ref + d`` in the scene, ``d = f b (1/z - 1/z0)``, so
``z = z0 / (1 + z0 d / (f b))``; ``d > 0`` is nearer than z0. As a stereo pair: left =
scene, right = reference, and a scene pixel ``u`` matches the reference at ``u - d``.
Binocular: ``z = f B / (d + doffs)``.

The matcher (:func:`match_disparity`) works coarse to fine; the disparity field lives on
the half-resolution grid (pyrDown's: half-resolution pixel i is full-resolution pixel 2 i)
and is up-sampled (pyrUp) once, at the end:

1. prefilter: a light Gaussian blur, then local mean / standard-deviation normalisation
   (removes uneven IR brightness: the zero-order spot, skin vs background reflectance,
   fall-off with distance) and a vertical high-pass; the local standard deviation is also
   the texture measure;
2. coarse search: SAD block matching (cv2.StereoBM) at quarter resolution (from 512 px
   wide and a ``min_disparity`` divisible by 4; else at half resolution) over the whole
   disparity range (a negative ``min_disparity`` covers surfaces farther than z0; both
   images are padded on the left so that StereoBM matches every column), with its
   uniqueness and speckle filters; pixels it rejects are filled from the accepted ones
   around them (normalised convolution over a Gaussian pyramid), then one round of
   slanted-plane propagation along rows lets each pixel adopt a neighbour's plane where
   that matches better, and one Lucas-Kanade step at that resolution, then Lucas-Kanade
   steps at half resolution after a quarter-resolution search (three below 1024 px wide,
   one above);
3. sub-pixel refinement: two 1-D Lucas-Kanade steps on the full-resolution normalised
   images with a per-pixel warp of the reference (sampled from a cubic up-sampling, so
   sub-pixel shifts are not biased towards integers) and Gaussian-weighted windows whose
   sums are taken on the half-resolution grid; the second step estimates each window's
   disparity (the windowed mean plus the increment) except at depth edges;
4. validity, on the half-resolution grid: texture threshold, the normalised matching
   residual of the refined disparity, convergence of the refinement, left-right
   consistency (as an ordering test: pixels whose reference column is claimed by a nearer
   surface are in the projector's shadow), a speckle filter, depth edges (where the
   windows straddle two surfaces), the disparity range and the [min_depth, max_depth]
   clamp; a full-resolution pixel takes the validity of its half-resolution pixel, and
   its disparity is interpolated from valid ones only.

Everything that depends only on the reference (its prefiltered, half-resolution and
up-sampled images) is computed once, when the reference is set; per-frame work arrays are
reused from frame to frame (per thread).

Threads: ``MatcherConfig.threads > 1`` splits the refinement into horizontal bands (with an
overlap) matched in a thread pool (the prefilter and the coarse search are whole-image
calls that OpenCV parallelises itself); OpenCV and numpy release the GIL. The result does
not depend on the number of threads.
"""

from __future__ import annotations

import math
import os
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.camera import Projector, save_projector
from stereofas_ros.errors import CalibrationError, ConfigError, ImageFormatError
from stereofas_ros.files import atomic_write_bytes

PREFILTERS = ('normalize', 'none')
_OVERSAMPLE = 2  # reference up-sampling factor along rows (cubic), for the sub-pixel warp
_PRE_SIGMA = 0.7  # px, Gaussian blur before normalisation (band-limits sharp dots)
_NORM_SIGMA = 0.8  # px, Gaussian scale of the local mean / std normalisation
_VHP_SIGMA = 2.0  # px, vertical scale of the column-wise high-pass after normalisation
_NORM_EPS = 0.25  # DN^2, keeps the normalisation finite on flat, dark areas
_MAX_STEP_PX = 2.0  # refinement may move a seed this far before the pixel is rejected
_PROP = (4,)  # half-resolution propagation distances (px)
_STEPS = 'IV'  # full-resolution refinement steps (see _lk_full)
_GUARD_PX = 0.5  # the final step smooths only where that moves d by less than this (px)
_MEAN_SCALE = 1.2  # the final step's mean of d: window sigma / the refinement's
_EDGE_PX = 4.0  # a larger disparity range over 3 x 3 half-resolution pixels is a depth edge
_KERNEL3 = np.ones((3, 3), np.uint8)
_QUARTER_MIN_WIDTH = 512  # from this width the coarse search runs at quarter resolution
_SMALL_QUARTER_WIDTH = 256  # a narrower quarter image: see _coarse_block, _half_steps
_BM_CAP = 31  # coarse StereoBM prefilter cap (<= 31 takes its fast 16-bit path)


# ------------------------------------------------------------------ depth <-> disparity

def depth_from_disparity(d: np.ndarray | float, fx: float, baseline_m: float, z0_m: float
                         ) -> np.ndarray:
    """Monocular speckle depth: ``z = z0 / (1 + z0 d / (f b))``.

    d: disparity in pixels (any shape, float; NaN = invalid). Returns float64 metres of the
    same shape, 0 where d is NaN/inf or the formula gives no positive finite depth.
    """
    _check_geometry(fx, baseline_m, z0_m)
    d = np.asarray(d, dtype=np.float64)
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        z = z0_m / (1.0 + z0_m * d / (fx * baseline_m))
    return np.where(np.isfinite(z) & (z > 0.0), z, 0.0)


def disparity_from_depth(z_m: np.ndarray | float, fx: float, baseline_m: float, z0_m: float
                         ) -> np.ndarray:
    """Inverse of :func:`depth_from_disparity`: ``d = f b (1/z - 1/z0)`` (pixels).

    z_m: metres (0 / NaN = invalid). Returns float64 pixels, NaN where z is invalid.
    """
    _check_geometry(fx, baseline_m, z0_m)
    z = np.asarray(z_m, dtype=np.float64)
    with np.errstate(divide='ignore', invalid='ignore'):
        d = fx * baseline_m * (1.0 / z - 1.0 / z0_m)
    return np.where(np.isfinite(z) & (z > 0.0), d, np.nan)


def depth_from_disparity_binocular(d: np.ndarray | float, fx: float, baseline_m: float,
                                   doffs: float = 0.0) -> np.ndarray:
    """Binocular depth ``z = f B / (d + doffs)``; doffs = cx_right - cx_left (pixels).

    Returns float64 metres, 0 where d is NaN or ``d + doffs <= 0``.
    """
    if not (math.isfinite(fx) and fx > 0.0):
        raise ConfigError(f'expected a positive focal length fx, got {fx}')
    if not (math.isfinite(baseline_m) and baseline_m != 0.0):
        raise ConfigError(f'expected a finite non-zero baseline, got {baseline_m}')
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


def _check_geometry(fx: float, baseline_m: float, z0_m: float) -> None:
    if not (math.isfinite(fx) and fx > 0.0):
        raise ConfigError(f'expected a positive focal length fx, got {fx}')
    if not (math.isfinite(baseline_m) and baseline_m != 0.0):
        raise ConfigError(f'expected a finite non-zero baseline, got {baseline_m}')
    if not (math.isfinite(z0_m) and z0_m > 0.0):
        raise ConfigError(f'expected a positive z0, got {z0_m}')


# -------------------------------------------------------------------------- configuration

@dataclass(frozen=True)
class MatcherConfig:
    """Parameters of :func:`match_disparity` (disparities in full-resolution pixels).

    block_size: matching window (odd, 5..31 px). The coarse SAD search uses this block at
        its resolution (2 px less at quarter resolution below 1024 px wide); the sub-pixel
        refinement uses a Gaussian window of sigma ``block_size / 4.4`` at full resolution.
    min_disparity, num_disparities: searched range ``[min, min + num)``; num a positive
        multiple of 32 (a multiple of 16 at half resolution). The default -32..63 covers
        0.22 m to 4 m on the default rig (f b = 22.4 px m, z0 = 0.6 m).
    uniqueness_ratio: coarse SAD uniqueness margin in percent (0 disables).
    texture_threshold: minimum local standard deviation of the prefiltered image, in 8-bit
        DN (uint16 input is taken as DN x 256); below it a pixel is invalid.
    speckle_window, speckle_range: connected regions of fewer than ``speckle_window`` pixels
        whose disparity differs from their surroundings by more than ``speckle_range`` px
        are invalidated (0 disables; the filter runs on the half-resolution grid, with a
        quarter of the window).
    lr_check: left-right (ordering) consistency tolerance in px, -1 disables: a pixel whose
        reference column is also claimed by a nearer surface to its right (u' > u with
        u' - d' < u - d - lr_check) is not lit by the projector (its shadow) or mismatched,
        and is invalid. With a negative baseline the test is mirrored.
    max_residual: largest accepted normalised matching residual of the refined disparity
        (0 = perfect, ~2 = unrelated images). 0.3 keeps the face pixels and rejects most
        pixels converged to a wrong match (off by over 5 %: 0.1 % of a frame, 0.2 % at 0.5).
    prefilter: 'normalize' (local mean / std, default) or 'none' (global standardisation).
    min_depth_m, max_depth_m: depth outside this range is invalid (0).
    subpixel: run the sub-pixel refinement (else the coarse disparity is returned).
    threads: worker threads (horizontal bands); 1 = none.
    """

    block_size: int = 11
    min_disparity: int = -32
    num_disparities: int = 96
    uniqueness_ratio: int = 5
    texture_threshold: float = 1.0
    speckle_window: int = 100
    speckle_range: float = 1.0
    lr_check: float = 1.0
    max_residual: float = 0.3
    prefilter: str = 'normalize'
    min_depth_m: float = 0.15
    max_depth_m: float = 6.0
    subpixel: bool = True
    threads: int = 1

    def validate(self) -> None:
        """Raise :class:`ConfigError` ("expected X, got Y") on any bad value."""
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f'expected a finite {f.name}, got {v}')
        if not (isinstance(self.block_size, int) and 5 <= self.block_size <= 31
                and self.block_size % 2 == 1):
            raise ConfigError(f'expected an odd block_size in [5, 31], got {self.block_size}')
        if not (isinstance(self.num_disparities, int) and self.num_disparities > 0
                and self.num_disparities % 32 == 0):
            raise ConfigError(
                f'expected num_disparities a positive multiple of 32, got {self.num_disparities}'
            )
        if not isinstance(self.min_disparity, int) or self.min_disparity % 2:
            raise ConfigError(f'expected an even integer min_disparity, got {self.min_disparity}')
        if not (0 <= self.uniqueness_ratio <= 100):
            raise ConfigError(
                f'expected uniqueness_ratio in [0, 100], got {self.uniqueness_ratio}')
        if self.texture_threshold < 0:
            raise ConfigError(
                f'expected texture_threshold >= 0, got {self.texture_threshold}')
        if self.speckle_window < 0 or self.speckle_range <= 0:
            raise ConfigError(
                'expected speckle_window >= 0 and speckle_range > 0, got'
                f' {self.speckle_window} and {self.speckle_range}'
            )
        if not (self.lr_check == -1 or self.lr_check >= 0):
            raise ConfigError(f'expected lr_check >= 0 or -1 (off), got {self.lr_check}')
        if not (0 < self.max_residual <= 4):
            raise ConfigError(f'expected max_residual in (0, 4], got {self.max_residual}')
        if self.prefilter not in PREFILTERS:
            raise ConfigError(f'expected prefilter in {PREFILTERS}, got {self.prefilter!r}')
        if not (0 <= self.min_depth_m < self.max_depth_m):
            raise ConfigError(
                'expected 0 <= min_depth_m < max_depth_m, got'
                f' {self.min_depth_m} and {self.max_depth_m}'
            )
        if not (isinstance(self.threads, int) and 1 <= self.threads <= 64):
            raise ConfigError(f'expected threads in [1, 64], got {self.threads}')

    @property
    def max_disparity(self) -> int:
        """Largest searched disparity (px)."""
        return self.min_disparity + self.num_disparities - 1


class DepthResult:
    """One frame's output.

    depth_mm: (H, W) uint16 millimetres, 0 = invalid. disparity: (H, W) float32 pixels, NaN
    where invalid (made on first access: the depth does not need it). valid: (H, W) bool.
    """

    def __init__(self, depth_mm: np.ndarray, disparity: np.ndarray | None,
                 valid: np.ndarray, *, disparity_half: np.ndarray | None = None) -> None:
        self.depth_mm = depth_mm
        self.valid = valid
        self._disparity = disparity
        self._half = disparity_half  # the half-resolution field it is up-sampled from

    @property
    def disparity(self) -> np.ndarray:
        if self._disparity is None:
            assert self._half is not None
            self._disparity, self._half = _full_disparity(self._half, self.valid), None
        return self._disparity

    def __repr__(self) -> str:
        h, w = self.depth_mm.shape
        return f'DepthResult({w}x{h}, {int(np.count_nonzero(self.valid))} valid)'


# ------------------------------------------------------------------------ image helpers

class _Scratch:
    """Per-thread scratch arrays, reused from frame to frame.

    A fresh temporary of a megabyte costs its page faults on every frame (the allocator
    hands large blocks back to the system when they are freed): some 3000 per 640x400
    frame, more time than much of the arithmetic. Keyed by (name, shape, dtype); nothing
    handed out here may escape to a caller.
    """

    def __init__(self) -> None:
        self._arrays: dict[tuple[str, tuple[int, ...], str], np.ndarray] = {}
        self._objects: dict[tuple, object] = {}

    def __call__(self, name: str, shape: tuple[int, ...], dtype: type = np.float32
                 ) -> np.ndarray:
        key = (name, tuple(shape), np.dtype(dtype).str)
        arr = self._arrays.get(key)
        if arr is None:
            if len(self._arrays) > 512:  # many image sizes: start afresh
                self._arrays.clear()
            arr = self._arrays[key] = np.empty(shape, dtype)
        return arr

    def stereo_bm(self, config: MatcherConfig, level: int, block: int) -> cv2.StereoBM:
        """The coarse matcher for ``config`` (it keeps its work buffers between calls)."""
        key = ('bm', level, block, config.num_disparities, config.min_disparity,
               config.uniqueness_ratio, config.speckle_window, config.speckle_range)
        bm = self._objects.get(key)
        if bm is None:
            if len(self._objects) > 16:
                self._objects.clear()
            bm = self._objects[key] = _coarse_matcher(config, level, block)
        return bm


_TLS = threading.local()


def _scratch() -> _Scratch:
    ws = getattr(_TLS, 'scratch', None)
    if ws is None:
        ws = _TLS.scratch = _Scratch()
    return ws


_CONSTS: dict[tuple[tuple[int, ...], str, float], np.ndarray] = {}


def _const(shape: tuple[int, ...], dtype: type, value: float) -> np.ndarray:
    """A cached read-only array filled with ``value`` (a source for masked copies)."""
    key = (tuple(shape), np.dtype(dtype).str, float(value))
    arr = _CONSTS.get(key)
    if arr is None:
        if len(_CONSTS) > 64:
            _CONSTS.clear()
        arr = np.full(shape, value, dtype)
        arr.flags.writeable = False
        _CONSTS[key] = arr
    return arr


def _mask(b: np.ndarray) -> np.ndarray:
    """A bool array as an OpenCV mask (uint8 0 / 1, no copy)."""
    return b.view(np.uint8)


def _ksize(sigma: float) -> int:
    return 2 * int(round(2.0 * sigma)) + 1


def _gauss(x: np.ndarray, sigma: float, dst: np.ndarray | None = None) -> np.ndarray:
    k = _ksize(sigma)
    return cv2.GaussianBlur(x, (k, k), sigma, dst=dst)


def _check_image(img: np.ndarray, name: str) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim != 2:
        raise ImageFormatError(f'expected a 2-D (H, W) {name}, got shape {img.shape}')
    if img.dtype not in (np.uint8, np.uint16):
        raise ImageFormatError(f'expected a uint8 or uint16 {name}, got {img.dtype}')
    return img


def as_float_dn(img: np.ndarray, name: str = 'image') -> np.ndarray:
    """(H, W) uint8 or uint16 to float32 in 8-bit DN (uint16 is taken as DN x 256; the
    matching itself does not depend on the scale, only the texture threshold does)."""
    img = _check_image(img, name)
    if img.dtype == np.uint8:
        return img.astype(np.float32)
    return img.astype(np.float32) * np.float32(1.0 / 256.0)


def prefilter(img_dn: np.ndarray, mode: str = 'normalize') -> tuple[np.ndarray, np.ndarray]:
    """Normalise an IR image for matching.

    img_dn: (H, W) float32 DN. Returns (normalised float32 image, local variance DN^2). The
    'normalize' mode divides out uneven brightness at a ~1.5 px scale, then removes
    vertically elongated structure (a high-pass along columns); 'none' only standardises
    globally (the variance is then still local, for the texture test).
    """
    n, v = _prefilter(img_dn, mode, None)
    if mode == 'none':
        return n, v
    return n, np.maximum(v - np.float32(_NORM_EPS), np.float32(0.0), out=v)


def _prefilter(img_dn: np.ndarray, mode: str, ws: _Scratch | None
               ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`prefilter`, in scratch arrays if ``ws`` is given; img_dn may also be the raw
    uint8 / uint16 image. Returns (normalised image, local variance + _NORM_EPS) ('none':
    the variance itself). Its other scratch arrays (pf_x, pf_t, pf_n) are free when it
    returns: the refinement reuses them (and pf_v once the variance is copied), which keeps
    a frame's working set smaller (measured: 4-8 % faster at 640x400)."""
    shape = img_dn.shape

    def buf(name: str) -> np.ndarray | None:
        return None if ws is None else ws(name, shape)

    if img_dn.dtype == np.float32:
        x = _gauss(img_dn, _PRE_SIGMA, dst=buf('pf_x'))
    else:  # the raw uint8 / uint16 image: the conversion to DN folded into the blur
        k = _gauss_kernel(_PRE_SIGMA)
        ky = k if img_dn.dtype == np.uint8 else k * np.float32(1.0 / 256.0)
        x = cv2.sepFilter2D(img_dn, cv2.CV_32F, k, ky, dst=buf('pf_x'))
    m = _gauss(x, _NORM_SIGMA, dst=buf('pf_m'))
    # var + eps = G(x^2) - m^2 + eps (can be a hair below eps from rounding: harmless)
    v = _gauss(cv2.multiply(x, x, dst=buf('pf_v')), _NORM_SIGMA, dst=buf('pf_v'))
    v = cv2.addWeighted(v, 1.0, cv2.multiply(m, m, dst=buf('pf_t')), -1.0, _NORM_EPS, dst=v)
    if mode == 'none':
        var = np.maximum(v - np.float32(_NORM_EPS), np.float32(0.0))
        s = float(np.std(x)) or 1.0
        return ((x - float(np.mean(x))) / s).astype(np.float32), var
    n = cv2.divide(cv2.subtract(x, m, dst=x), cv2.sqrt(v, dst=buf('pf_t')), dst=buf('pf_n'))
    # Vertical high-pass, n - G_y(n): brightness structures elongated along columns (a nose
    # ridge's shading line, a cheek's outline) carry x-gradients that are not in the
    # reference and would bias the horizontal match; the 2-D dot texture survives it.
    n = cv2.sepFilter2D(n, cv2.CV_32F, _ONE, _vhp_kernel(), dst=m)
    return n, v


_KERNELS: dict[tuple[str, float], np.ndarray] = {}


def _gauss_kernel(sigma: float) -> np.ndarray:
    key = ('g', sigma)
    if key not in _KERNELS:
        _KERNELS[key] = cv2.getGaussianKernel(_ksize(sigma), sigma, cv2.CV_32F)
    return _KERNELS[key]


def _vhp_kernel() -> np.ndarray:
    """delta - Gaussian(_VHP_SIGMA): the column-wise high-pass as one filter."""
    key = ('vhp', _VHP_SIGMA)
    if key not in _KERNELS:
        k = -cv2.getGaussianKernel(_ksize(_VHP_SIGMA), _VHP_SIGMA, cv2.CV_32F)
        k[len(k) // 2] += 1.0
        _KERNELS[key] = k
    return _KERNELS[key]


_ONE = np.ones((1, 1), np.float32)


def _to_u8(n: np.ndarray, scale: float, out: np.ndarray | None = None) -> np.ndarray:
    """``n * scale + 128`` rounded and saturated to uint8."""
    return cv2.addWeighted(n, scale, n, 0.0, 128.0, dst=out, dtype=cv2.CV_8U)


class _Warper:
    """A normalised image up-sampled _OVERSAMPLE x along rows (cubic), so that sampling it
    at fractional columns ``u - d(u, v)`` with linear interpolation is nearly cubic-exact
    (the speckle is band-limited by the prefilter's blur)."""

    def __init__(self, img: np.ndarray) -> None:
        h, w = img.shape
        self.up = cv2.resize(img, (w * _OVERSAMPLE, h), interpolation=cv2.INTER_CUBIC)
        self.cols = np.ascontiguousarray(np.broadcast_to(
            (np.arange(w, dtype=np.float32) * _OVERSAMPLE + (_OVERSAMPLE - 1) / 2.0)[None, :],
            (h, w)))
        self.rows = np.ascontiguousarray(np.broadcast_to(
            np.arange(h, dtype=np.float32)[:, None], (h, w)))
        self.cols_h = np.ascontiguousarray(self.cols[: (h + 1) // 2, 0::2])  # pyrDown's grid


@dataclass
class PreparedImage:
    """A right / reference image prepared once for :func:`match_disparity`."""

    shape: tuple[int, int]
    norm: np.ndarray
    full: _Warper = field(repr=False)
    half: _Warper = field(repr=False)
    half_u8: np.ndarray = field(repr=False)
    u8_scale: float = 40.0
    quarter: _Warper | None = field(default=None, repr=False)  # large images only
    quarter_u8: np.ndarray | None = field(default=None, repr=False)
    quarter_scale: float = 40.0


def prepare_image(img: np.ndarray, config: MatcherConfig | None = None,
                  name: str = 'reference') -> PreparedImage:
    """Prefilter and up-sample a right / reference image (uint8 or uint16, (H, W))."""
    config = config or MatcherConfig()
    norm, _ = prefilter(as_float_dn(img, name), config.prefilter)
    half = cv2.pyrDown(norm)
    scale = _u8_scale(half)
    prepared = PreparedImage(norm.shape, norm, _Warper(norm), _Warper(half),
                             _to_u8(half, scale), scale)
    if norm.shape[1] >= _QUARTER_MIN_WIDTH:
        quarter = cv2.pyrDown(half)
        q_scale = _u8_scale(quarter)
        prepared.quarter = _Warper(quarter)
        prepared.quarter_u8 = _to_u8(quarter, q_scale)
        prepared.quarter_scale = q_scale
    return prepared


def _u8_scale(img: np.ndarray) -> float:
    sd = float(np.std(img))
    return 40.0 / sd if sd > 1e-6 else 40.0


def _coarse_level(right: PreparedImage, config: MatcherConfig) -> int:
    """1 (half resolution) or, for images from _QUARTER_MIN_WIDTH wide whose disparity
    range allows it, 2."""
    return 2 if right.quarter is not None and config.min_disparity % 4 == 0 else 1


def _small_quarter(right: PreparedImage, level: int) -> bool:
    """A quarter-resolution search on an image under 4 * _SMALL_QUARTER_WIDTH px wide: there
    the speckle is only a pixel or two across at quarter resolution, too fine for that grid."""
    return level == 2 and right.quarter_u8 is not None and \
        right.quarter_u8.shape[1] < _SMALL_QUARTER_WIDTH


def _coarse_block(right: PreparedImage, config: MatcherConfig, level: int) -> int:
    """The coarse SAD block: ``block_size``, 2 px less on a small quarter-resolution grid,
    where a block covers 16x its area in full-resolution pixels (on the synthetic faces at
    640x400, 9 of 11 gave 99.7 % of the face within 1 %, 11 gave 98.1 % and 7 98.8 %)."""
    return max(5, config.block_size - 2) if _small_quarter(right, level) else config.block_size


def _half_steps(right: PreparedImage, level: int) -> str:
    """Half-resolution refinement steps after a quarter-resolution search (see _lk_full): a
    small quarter grid leaves the seed farther off, three steps bring it in."""
    return 'IIV' if _small_quarter(right, level) else 'I'


# ---------------------------------------------------------------------------- matching

def _seed_fill(d: np.ndarray, v: np.ndarray, ws: _Scratch, levels: int = 4
               ) -> tuple[np.ndarray, np.ndarray]:
    """Give each pixel without a seed a value from the seeds around it: normalised
    convolution over a Gaussian pyramid (push-pull), i.e. the Gaussian-weighted mean of the
    nearest seeds at the finest scale that has any. Returns (d, all-true)."""
    n = int(np.count_nonzero(v))
    if n == 0 or n == v.size:
        return d, v
    shape = d.shape
    weight = ws('sf_w', shape)
    np.copyto(weight, v)
    num = [cv2.multiply(d, weight, dst=ws('sf_n', shape))]
    den = [weight]
    for _ in range(levels):
        num.append(cv2.pyrDown(num[-1]))
        den.append(cv2.pyrDown(den[-1]))
    for k in range(levels - 1, -1, -1):  # pull: empty cells take the coarser level's
        size = (num[k].shape[1], num[k].shape[0])
        up_n = cv2.pyrUp(num[k + 1], dstsize=size)
        up_d = cv2.pyrUp(den[k + 1], dstsize=size)
        if k == 0:
            fill = cv2.divide(up_n, cv2.max(up_d, 1e-6, dst=up_d), dst=up_n)
            out = ws('sf_d', shape)
            np.copyto(out, d)
            cv2.copyTo(fill, _mask(np.logical_not(v, out=ws('sf_inv', shape, bool))), out)
        else:
            empty = cv2.compare(den[k], 1e-3, cv2.CMP_LE)
            cv2.copyTo(up_n, empty, num[k])
            cv2.copyTo(up_d, empty, den[k])
    has = ws('sf_has', shape, bool)
    has.fill(True)
    return out, has


class _SubWarper:
    """Rows ``rows.start .. rows.start + shape[0]`` of a :class:`_Warper`, sampled at
    ``u - d`` for a (shape) disparity map (so bands can be matched independently)."""

    def __init__(self, base: _Warper, rows: slice, shape: tuple[int, int]) -> None:
        self._up = base.up[rows.start:rows.start + shape[0]]
        self._cols = base.cols[: shape[0]]
        self._cols_h = base.cols_h[: (shape[0] + 1) // 2]
        self._r = base.rows[: shape[0]]

    def warp(self, d: np.ndarray, ws: _Scratch, name: str) -> np.ndarray:
        """The warp into scratch array ``name`` (and ``name + '_map'``)."""
        mx = cv2.scaleAdd(d, -float(_OVERSAMPLE), self._cols, dst=ws(name + '_map', d.shape))
        return self._remap(mx, ws(name, d.shape))

    def warp_half(self, dh: np.ndarray, ws: _Scratch, name: str, map_name: str = ''
                  ) -> np.ndarray:
        """The warp for the pyrUp of a half-resolution disparity field ``dh``: pyrUp is
        linear and keeps linear ramps, so the sampling map is the pyrUp of the
        half-resolution map (the borders aside, where pyrUp reflects). The map goes to
        scratch array ``map_name`` (default ``name + '_map'``)."""
        mh = cv2.scaleAdd(dh, -float(_OVERSAMPLE), self._cols_h[:dh.shape[0]],
                          dst=ws(name + '_hmap', dh.shape))
        shape = self._cols.shape
        mx = cv2.pyrUp(mh, dstsize=(shape[1], shape[0]),
                       dst=ws(map_name or name + '_map', shape))
        return self._remap(mx, ws(name, shape))

    def _remap(self, mx: np.ndarray, out: np.ndarray) -> np.ndarray:
        return cv2.remap(self._up, mx, self._r, cv2.INTER_LINEAR, dst=out,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _sq_cost(warper: _SubWarper, target: np.ndarray, d: np.ndarray, sigma: float,
             ws: _Scratch, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(windowed squared residual, the warp) of disparity d, in scratch arrays ``name*``."""
    rw = warper.warp(d, ws, name + '_w')
    r = cv2.subtract(rw, target, dst=ws(name + '_r', d.shape))
    return _gauss(cv2.multiply(r, r, dst=r), sigma, dst=ws(name + '_c', d.shape)), rw


def _shift_cols(src: np.ndarray, k: int, out: np.ndarray) -> np.ndarray:
    """np.roll(src, k, axis=1) into ``out``."""
    out[:, k:] = src[:, :-k]
    out[:, :k] = src[:, -k:]
    return out


def _propagate(warper: _SubWarper, target: np.ndarray, d: np.ndarray, sigma: float,
               steps: Sequence[int], ws: _Scratch) -> tuple[np.ndarray, np.ndarray]:
    """Slanted-plane propagation along rows: each pixel tries its left and right
    neighbours' planes at distance k and keeps the one with the lowest windowed SSD.
    Returns the disparity and its warp (the warp is per pixel, so it is assembled from the
    candidates' warps as the disparity is)."""
    shape = d.shape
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


def _lk_half(warper: _SubWarper, target: np.ndarray, d: np.ndarray, rw: np.ndarray,
             sigma: float, ws: _Scratch) -> np.ndarray:
    """One 1-D Lucas-Kanade step along rows at half resolution (the windowed Gauss-Newton
    increment, clipped to +-1 px). rw: the warp of d."""
    shape = d.shape
    r = cv2.subtract(rw, target, dst=ws('lh_r', shape))
    g = cv2.Sobel(rw, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, dst=ws('lh_g', shape))
    a = _gauss(cv2.multiply(g, g, dst=ws('lh_t', shape)), sigma, dst=ws('lh_a', shape))
    a_inv = np.reciprocal(np.maximum(a, np.float32(1e-6), out=a), out=a)
    b = _gauss(cv2.multiply(g, r, dst=r), sigma, dst=ws('lh_t', shape))
    b = np.clip(cv2.multiply(b, a_inv, dst=b), -1.0, 1.0, out=b)
    return cv2.add(d, b, dst=ws('lh_d', shape))


def _lk_full(warper: _SubWarper, target: np.ndarray, dh: np.ndarray, steps: str,
             sigma_h: float, ws: _Scratch) -> tuple[np.ndarray, np.ndarray]:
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
        r = cv2.subtract(rw, target, dst=ws('pf_x', full))  # see _prefilter: free
        hd = ws('lf_hd', half)
        if i == len(steps) - 1:  # the residual, for validity
            r2 = _gauss(cv2.pyrDown(cv2.multiply(r, r, dst=ws('pf_t', full)), dst=hd),
                        sigma_h, dst=ws('lf_r2', half))
        g = cv2.Sobel(rw, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, dst=ws('pf_n', full))
        if a_inv is None:
            a = _gauss(cv2.pyrDown(cv2.multiply(g, g, dst=rw), dst=hd), sigma_h,
                       dst=ws('lf_ainv', half))
            a_inv = np.reciprocal(np.maximum(a, np.float32(1e-6), out=a), out=a)
        b = _gauss(cv2.pyrDown(cv2.multiply(g, r, dst=r), dst=hd), sigma_h,
                   dst=ws('lf_b', half))
        b = cv2.multiply(b, a_inv, dst=b)
        inc = cv2.add(dh, np.clip(b, -1.0, 1.0, out=hd), dst=ws(f'lf_inc{i % 2}', half))
        if step == 'V':
            smooth = cv2.add(_gauss(dh, _MEAN_SCALE * sigma_h, dst=ws('lf_mean', half)), b,
                             dst=b)
            keep = cv2.compare(cv2.absdiff(smooth, inc, dst=hd), _GUARD_PX, cv2.CMP_LT,
                               dst=ws('lf_keep', half, np.uint8))
            cv2.copyTo(smooth, keep, inc)
        dh = inc
    return dh, r2


def _coarse_matcher(config: MatcherConfig, level: int, block: int) -> cv2.StereoBM:
    # StereoBM needs a multiple of 16 disparities: the range is rounded up at level 2 (the
    # valid range stays the configured one)
    num = -(-config.num_disparities // (16 << level)) * 16
    bm = cv2.StereoBM_create(numDisparities=num, blockSize=block)
    bm.setMinDisparity(config.min_disparity >> level)
    bm.setUniquenessRatio(int(config.uniqueness_ratio))
    bm.setTextureThreshold(0)  # texture is judged on the unnormalised image, below
    bm.setPreFilterCap(_BM_CAP)
    bm.setSpeckleWindowSize(max(config.speckle_window // 4, 0))
    bm.setSpeckleRange(max(int(round(config.speckle_range * 8)), 1))
    bm.setDisp12MaxDiff(-1)  # left-right consistency is checked on the refined result
    return bm


def _half_rows(rows: slice, level: int = 1) -> slice:
    """The rows of pyramid level ``level`` (pyrDown's grid) under full-resolution rows."""
    f = 1 << level
    return slice(rows.start // f, (rows.stop + f - 1) // f)


def _coarse(left_norm: np.ndarray, right: PreparedImage, config: MatcherConfig, level: int,
            ws: _Scratch) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The coarse search on the whole image at pyramid level ``level`` (pyrDown's grid:
    a level-1 pixel i is full-resolution pixel 2 i): StereoBM, its rejected pixels filled
    from the accepted ones around them. Returns (level-1 left image, coarse left image,
    disparity in coarse pixels, valid), scratch arrays. (StereoBM's speckle filter and the
    fill reach far, so bands are split off only after this.)"""
    h, w = left_norm.shape
    lh = cv2.pyrDown(left_norm, dst=ws('co_lh', ((h + 1) // 2, (w + 1) // 2)))
    lc, ref_u8, scale = lh, right.half_u8, right.u8_scale
    if level == 2:
        lc = cv2.pyrDown(lh, dst=ws('co_lq', ((lh.shape[0] + 1) // 2, (lh.shape[1] + 1) // 2)))
        ref_u8, scale = right.quarter_u8, right.quarter_scale
    shape = lc.shape
    block = _coarse_block(right, config, level)
    bm = ws.stereo_bm(config, level, block)
    l8 = _to_u8(lc, scale, ws('co_u8', shape, np.uint8))
    # StereoBM leaves its first max_disparity + block / 2 columns without a result; both
    # images are padded on the left (mirrored) by as much, so that every real column is
    # matched (surfaces farther than z0 match the reference to their right there).
    pad = max(0, bm.getMinDisparity() + bm.getNumDisparities() - 1 + block // 2)
    if pad:
        padded = (shape[0], shape[1] + pad)
        l8 = cv2.copyMakeBorder(l8, 0, 0, pad, 0, cv2.BORDER_REFLECT_101,
                                dst=ws('co_l8p', padded, np.uint8))
        ref_u8 = cv2.copyMakeBorder(ref_u8, 0, 0, pad, 0, cv2.BORDER_REFLECT_101,
                                    dst=ws('co_r8p', padded, np.uint8))
    d16 = bm.compute(l8, ref_u8, disparity=ws('co_d16', l8.shape, np.int16))[:, pad:]
    seed = np.greater_equal(d16, (config.min_disparity >> level) * 16,
                            out=ws('co_seed', shape, bool))
    dc = cv2.multiply(d16, 1.0 / 16.0, dtype=cv2.CV_32F, dst=ws('co_d', shape))
    dc, ok = _seed_fill(dc, seed, ws)
    return lh, lc, dc, ok


def _refine_band(left_norm: np.ndarray, lh: np.ndarray, lc: np.ndarray, dc: np.ndarray,
                 ok: np.ndarray, var_h: np.ndarray, right: PreparedImage,
                 config: MatcherConfig, level: int, rows: slice, limits: tuple[float, float]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Refine the coarse disparity of rows ``rows`` (start a multiple of 2 ** level) of the
    left image. lh, var_h: whole level-1 fields; lc, dc, ok: the whole coarse ones. Returns
    the disparity (in full-resolution pixels) and its validity on the half-resolution grid
    of those rows, as scratch arrays of the calling thread. ``limits``: the range of valid
    disparities (px)."""
    ws = _scratch()
    h_rows, c_rows = _half_rows(rows), _half_rows(rows, level)
    ln = left_norm[rows]
    lc, dc = lc[c_rows], dc[c_rows]
    coarse = dc.shape
    ok_band = ws('rb_okc', coarse, bool)
    np.copyto(ok_band, ok[c_rows])
    ok = ok_band
    sigma = config.block_size / 4.4
    sigma_h = math.sqrt(max(sigma * sigma - 1.0, 0.25)) / 2.0
    if config.subpixel:
        warper = _SubWarper(right.half if level == 1 else right.quarter, c_rows, coarse)
        scale = max(1, int(round(coarse[1] / 320)))  # distances grow with the image
        dc, rw = _propagate(warper, lc, dc, 0.6 * sigma, tuple(k * scale for k in _PROP),
                            ws)
        dc = _lk_half(warper, lc, dc, rw, 0.6 * sigma, ws)
    dc = cv2.multiply(dc, 2.0, dst=ws('rb_dc', coarse))  # in level-(level - 1) pixels
    if level == 2:  # steps at half resolution, then on the half-resolution grid
        lh = lh[h_rows]
        if config.subpixel:
            dc, _ = _lk_full(_SubWarper(right.half, h_rows, lh.shape), lh, dc,
                             _half_steps(right, level), sigma_h, ws)
        half = lh.shape
        dc = cv2.pyrUp(cv2.multiply(dc, 2.0, dst=ws('rb_dc', coarse)),
                       dstsize=(half[1], half[0]), dst=ws('rb_dh', half))
        ok_h = ws('rb_ok', half, bool)
        cv2.resize(_mask(ok), (half[1], half[0]), dst=_mask(ok_h),
                   interpolation=cv2.INTER_NEAREST)
        ok = ok_h
    dh0, half = dc, dc.shape  # full-resolution pixels on the half-resolution grid
    test = ws('rb_test', half, bool)
    if config.subpixel:
        full_warper = _SubWarper(right.full, rows, ln.shape)
        dh, r2 = _lk_full(full_warper, ln, dh0, _STEPS, sigma_h, ws)
        ok &= np.less(r2, np.float32(config.max_residual), out=test)
        ok &= np.less(cv2.absdiff(dh, dh0, dst=ws('rb_t', half)), np.float32(_MAX_STEP_PX),
                      out=test)
    else:
        dh = dh0
    tex = config.texture_threshold ** 2 + (_NORM_EPS if config.prefilter != 'none' else 0.0)
    ok &= np.greater(var_h[h_rows], np.float32(tex), out=test)
    ok &= np.greater_equal(dh, np.float32(limits[0]), out=test)
    ok &= np.less_equal(dh, np.float32(limits[1]), out=test)  # and rejects NaN
    return dh, ok


def _halo(config: MatcherConfig, level: int = 1) -> int:
    """Rows of overlap between bands: the vertical reach of the refinement's filters."""
    return (2 * config.block_size + 20) * level


def _bands(height: int, n: int, halo: int, align: int = 2) -> list[tuple[slice, slice]]:
    """Split rows into n bands: (computed rows with halo, rows kept), starts multiples of
    ``align``."""
    if n <= 1:
        return [(slice(0, height), slice(0, height))]
    edges = [int(round(i * height / n / align)) * align for i in range(n + 1)]
    edges[-1] = height
    out = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        lo = max(0, (a - halo) // align * align)
        hi = min(height, b + halo)
        out.append((slice(lo, hi), slice(a, b)))
    return out


def _ordering_check(d: np.ndarray, valid: np.ndarray, tol: float, mirrored: bool = False,
                    reach: float | None = None, spacing: float = 1.0,
                    ws: _Scratch | None = None) -> np.ndarray:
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
    ws = ws or _Scratch()
    h, w = d.shape
    col = np.subtract(np.arange(w, dtype=np.float32)[None, :] * np.float32(spacing), d,
                      out=ws('lf_r2', (h, w)))  # (free: see _match_half)
    if mirrored:  # c' > c + tol for some u' < u: the same test on the mirrored, negated row
        col = np.negative(col[:, ::-1], out=ws('oc_colm', (h, w)))
        flipped = ws('oc_valid', (h, w), bool)
        np.copyto(flipped, valid[:, ::-1])
        valid = flipped
    invalid = np.logical_not(valid, out=ws('oc_inv', (h, w), bool))
    cv2.copyTo(_const((h, w), np.float32, np.inf), _mask(invalid), col)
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


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(n: int) -> ThreadPoolExecutor:
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix='stereofas-depth')
    return _POOLS[n]


def _match_half(left: np.ndarray, right: PreparedImage, config: MatcherConfig,
                mirrored: bool, limits: tuple[float, float] = (-math.inf, math.inf)
                ) -> tuple[np.ndarray, np.ndarray]:
    """The matcher on the half-resolution grid the disparity lives on: (disparity in
    full-resolution pixels, valid), scratch arrays. Invalid pixels hold the mean of their
    valid neighbours (so that up-sampling does not bleed invalid values into valid pixels).
    ``limits``: a further range of valid disparities (px)."""
    left = _check_image(left, 'speckle image')
    if left.shape != right.shape:
        raise ImageFormatError(
            f'expected an image of {right.shape[1]}x{right.shape[0]} (the reference size),'
            f' got {left.shape[1]}x{left.shape[0]}'
        )
    h, w = left.shape
    if h < 2 * config.block_size or w <= config.num_disparities + 2 * config.block_size:
        raise ImageFormatError(
            f'expected an image larger than the search window, got {w}x{h} for block'
            f' {config.block_size} and {config.num_disparities} disparities'
        )
    limits = (max(config.min_disparity - 0.5, limits[0]),
              min(config.max_disparity + 0.5, limits[1]))
    ws = _scratch()
    norm, var = _prefilter(left, config.prefilter, ws)
    var_h = ws('m_var_h', ((h + 1) // 2, (w + 1) // 2))  # + _NORM_EPS, see _refine_band
    np.copyto(var_h, var[::2, ::2])  # (the refinement reuses var's array)
    level = _coarse_level(right, config)
    lh, lc, dc, okc = _coarse(norm, right, config, level, ws)
    bands = _bands(h, config.threads, _halo(config, level), 1 << level)
    if len(bands) == 1:
        dh, ok = _refine_band(norm, lh, lc, dc, okc, var_h, right, config, level,
                              bands[0][0], limits)
    else:
        dh_all = ws('m_dh', lh.shape)
        ok_all = ws('m_ok', lh.shape, bool)

        def run(band: tuple[slice, slice]) -> None:
            rows, keep = band
            d, v = _refine_band(norm, lh, lc, dc, okc, var_h, right, config, level, rows,
                                limits)
            keep_h = _half_rows(keep)
            k = slice(keep_h.start - rows.start // 2, keep_h.stop - rows.start // 2)
            dh_all[keep_h] = d[k]
            ok_all[keep_h] = v[k]

        list(_pool(len(bands)).map(run, bands))
        dh, ok = dh_all, ok_all
    half = dh.shape
    # The validity filters run on the half-resolution grid the disparity lives on. Their
    # temporaries reuse the refinement's (lf_hd, lf_b, lf_mean, lf_r2, lf_ainv, rb_test, rb_t:
    # free once it returned; never dh or ok), which keeps a frame's working set small.
    if config.lr_check >= 0:
        ok = _ordering_check(dh, ok, config.lr_check, mirrored,
                             reach=config.num_disparities + 2, spacing=2.0, ws=ws)
    invalid = np.logical_not(ok, out=ws('rb_test', half, bool))
    if config.speckle_window > 0:
        d16 = np.rint(cv2.multiply(dh, 16.0, dst=ws('lf_hd', half)), out=ws('lf_hd', half))
        d16 = cv2.copyTo(_const(half, np.int16, -32768), _mask(invalid),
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
    cv2.copyTo(fill, _mask(invalid), dh)
    # Depth edges: where the disparity jumps by more than _EDGE_PX across a 3 x 3
    # neighbourhood, the refinement's windows straddle two surfaces and the up-sampling
    # would blend them: invalid.
    rng = cv2.subtract(cv2.dilate(dh, _KERNEL3, dst=ws('lf_hd', half)),
                       cv2.erode(dh, _KERNEL3, dst=ws('lf_b', half)), dst=ws('lf_hd', half))
    ok &= np.less_equal(rng, np.float32(_EDGE_PX), out=invalid)
    return dh, ok


def _full(x: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A half-resolution field up-sampled to full resolution (pyrUp), a new array."""
    return cv2.pyrUp(x, dstsize=(shape[1], shape[0]), dst=np.empty(shape, x.dtype))


def _full_mask(ok: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A half-resolution mask up-sampled to full resolution (nearest), a new array."""
    out = np.empty(shape, bool)
    cv2.resize(_mask(ok), (shape[1], shape[0]), dst=_mask(out),
               interpolation=cv2.INTER_NEAREST)
    return out


def _full_disparity(dh: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The half-resolution disparity up-sampled to ``valid``'s full resolution, NaN where
    not valid (a new array)."""
    disp = _full(dh, valid.shape)
    cv2.copyTo(_const(disp.shape, np.float32, np.nan), _mask(~valid), disp)
    return disp


def match_disparity(left: np.ndarray, right: PreparedImage, config: MatcherConfig | None = None,
                    mirrored: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Disparity of ``left`` against a prepared ``right`` image (left u <-> right u - d).

    left: (H, W) uint8 or uint16, the same size as ``right``. mirrored: the other view is on
    the left (negative baseline), for the ordering test. Returns
    (disparity float32 pixels with NaN where invalid, valid bool), both (H, W).
    """
    config = config or MatcherConfig()
    config.validate()
    dh, ok = _match_half(left, right, config, mirrored)
    valid = _full_mask(ok, right.shape)
    return _full_disparity(dh, valid), valid


# ---------------------------------------------------------------------- the two modes

class SpeckleDepth:
    """Monocular speckle depth against the reference image recorded at z0.

    fx: IR focal length (px) or anything with ``intrinsics.fx`` (a CameraModel).
    projector: baseline (m, signed) and z0 (m). reference: (H, W) uint8 or uint16 speckle
    image of a flat wall at z0 (16-bit: DN x 256).
    """

    def __init__(self, fx: float | object, projector: Projector, reference: np.ndarray,
                 config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig()
        self.config.validate()
        fx_val = float(getattr(getattr(fx, 'intrinsics', None), 'fx', fx))
        _check_geometry(fx_val, projector.baseline_m, projector.z0_m)
        self.fx = fx_val
        self.projector = projector
        self.set_reference(reference)

    @property
    def fb(self) -> float:
        """f * b (pixel-metres)."""
        return self.fx * self.projector.baseline_m

    @property
    def shape(self) -> tuple[int, int]:
        return self._ref.shape

    def set_reference(self, reference: np.ndarray) -> None:
        """Replace the reference image (e.g. after a live reload)."""
        self._ref = prepare_image(reference, self.config, 'reference')

    def compute(self, speckle: np.ndarray) -> DepthResult:
        """Depth of one speckle frame ((H, W) uint8 or uint16, the reference's size)."""
        z0, fb, c = self.projector.z0_m, self.fb, self.config
        # [min_depth, max_depth] as disparities: d = f b (1 / z - 1 / z0), decreasing in z
        # for f b > 0
        ends = sorted((fb * (1.0 / min(c.max_depth_m, 65.535) - 1.0 / z0),
                       fb * (1.0 / c.min_depth_m - 1.0 / z0) if c.min_depth_m > 0
                       else math.copysign(math.inf, fb)))
        dh, ok = _match_half(speckle, self._ref, c, fb < 0, (ends[0], ends[1]))
        shape = self._ref.shape
        valid = _full_mask(ok, shape)
        # z = z0 / (1 + z0 d / (f b)) in millimetres, on the half-resolution grid (z is
        # smooth in d: up-sampling z or d first differs by ~0.01 mm)
        ws = _scratch()
        t = cv2.scaleAdd(dh, z0 / fb, _const(dh.shape, np.float32, 1.0),
                         dst=ws('rb_t', dh.shape))
        z_mm = cv2.divide(z0 * 1000.0, t, dst=t)  # finite: d is in range or a fill
        z_full = cv2.pyrUp(z_mm, dstsize=(shape[1], shape[0]), dst=ws('pf_x', shape))  # free
        depth_mm = cv2.multiply(z_full, _mask(valid), dtype=cv2.CV_16U)
        return DepthResult(depth_mm, None, valid, disparity_half=dh.copy())


class BinocularDepth:
    """Depth from two rectified IR views: ``z = f B / (d + doffs)``.

    The config's disparity range applies to d (left u <-> right u - d); the default
    binocular range is 0..127.
    """

    def __init__(self, fx: float | object, baseline_m: float, doffs: float = 0.0,
                 config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig(min_disparity=0, num_disparities=128)
        self.config.validate()
        self.fx = float(getattr(getattr(fx, 'intrinsics', None), 'fx', fx))
        depth_from_disparity_binocular(0.0, self.fx, baseline_m, doffs)  # validates
        self.baseline_m = baseline_m
        self.doffs = float(doffs)

    def compute(self, left: np.ndarray, right: np.ndarray) -> DepthResult:
        left_dn = as_float_dn(left, 'left image')
        right_dn = as_float_dn(right, 'right image')
        if left_dn.shape != right_dn.shape:
            raise ImageFormatError(
                f'expected left and right images of one size, got {left_dn.shape[::-1]} and'
                f' {right_dn.shape[::-1]}'
            )
        disp, valid = match_disparity(left, prepare_image(right, self.config, 'right image'),
                                      self.config)
        z = depth_from_disparity_binocular(np.where(valid, disp, np.nan), self.fx,
                                           self.baseline_m, self.doffs)
        depth_mm = depth_to_mm(z, self.config.min_depth_m, self.config.max_depth_m)
        valid &= depth_mm > 0
        disp[~valid] = np.nan
        return DepthResult(depth_mm, disp, valid)


# ------------------------------------------------------------------- depth calibration

@dataclass(frozen=True)
class ProjectorCalibration:
    """Result of :func:`calibrate_projector`.

    fb: f * b (pixel-metres); baseline_m = fb / fx; z0_m: the refined reference distance;
    distances_m and disparities_px: the captures' known distances and measured median
    disparities; residuals_px: measured minus fitted disparity; projector: ready to save.
    """

    fb: float
    baseline_m: float
    z0_m: float
    distances_m: tuple[float, ...]
    disparities_px: tuple[float, ...]
    residuals_px: tuple[float, ...]
    projector: Projector

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(np.mean(np.square(self.residuals_px))))


def measure_plane_disparity(speckle: np.ndarray, reference: np.ndarray | PreparedImage,
                            config: MatcherConfig | None = None, min_valid: float = 0.2
                            ) -> float:
    """Median disparity (px) of a speckle image of a flat wall against the reference."""
    config = config or MatcherConfig()
    ref = reference if isinstance(reference, PreparedImage) else prepare_image(reference,
                                                                               config)
    disp, valid = match_disparity(speckle, ref, config)
    if valid.mean() < min_valid:
        raise CalibrationError(
            f'expected at least {min_valid:.0%} valid pixels on the wall, got'
            f' {valid.mean():.1%}'
        )
    return float(np.median(disp[valid]))


def calibrate_projector(captures: Sequence[tuple[np.ndarray, float]], reference: np.ndarray,
                        fx: float, initial: Projector, config: MatcherConfig | None = None
                        ) -> ProjectorCalibration:
    """Estimate f b and refine z0 from speckle images of a flat wall at known distances.

    captures: (speckle image, true distance in metres) pairs, two or more distinct
    distances. The measured median disparities are fitted by least squares to
    ``d = fb (1/z) - fb / z0`` (linear in 1/z: slope fb, intercept -fb / z0). The sign of
    the fitted fb gives the side of the projector. ``initial`` supplies the reference path.
    """
    if not (math.isfinite(fx) and fx > 0):
        raise ConfigError(f'expected a positive focal length fx, got {fx}')
    if len(captures) < 2:
        raise CalibrationError(f'expected at least 2 captures, got {len(captures)}')
    z = np.array([float(c[1]) for c in captures])
    if not np.all(np.isfinite(z) & (z > 0)):
        raise CalibrationError(f'expected positive distances, got {z.tolist()}')
    if np.ptp(1.0 / z) < 1e-6:
        raise CalibrationError(f'expected at least two different distances, got {z.tolist()}')
    config = config or MatcherConfig()
    ref = prepare_image(reference, config)
    d = np.array([measure_plane_disparity(img, ref, config) for img, _ in captures])
    a = np.stack([1.0 / z, np.ones_like(z)], axis=1)
    (fb, c), *_ = np.linalg.lstsq(a, d, rcond=None)
    if abs(c) < 1e-9 or -fb / c <= 0:
        raise CalibrationError(
            f'expected a fit with a positive z0, got fb = {fb:.4g}, intercept = {c:.4g}')
    z0 = float(-fb / c)
    residuals = d - a @ np.array([fb, c])
    proj = Projector(float(fb / fx), z0, initial.reference)
    proj.validate()
    return ProjectorCalibration(float(fb), float(fb / fx), z0, tuple(z.tolist()),
                                tuple(d.tolist()), tuple(residuals.tolist()), proj)


def build_reference(frames: Sequence[np.ndarray], scale: float = 128.0) -> np.ndarray:
    """Average N speckle frames of the wall at z0 into a (H, W) uint16 reference.

    frames: (H, W) uint8 (or uint16, taken as DN x 256). The result is the mean in 8-bit DN
    times ``scale`` (default 128, as the synthetic camera's and the shipped reference), so
    averaged sub-DN detail survives and values up to 511 DN do not saturate.
    """
    if len(frames) == 0:
        raise CalibrationError('expected at least one frame, got none')
    acc = None
    for i, f in enumerate(frames):
        x = as_float_dn(f, f'frame {i}')
        if acc is None:
            acc = np.zeros(x.shape, np.float64)
        elif x.shape != acc.shape:
            raise ImageFormatError(
                f'expected frames of {acc.shape[1]}x{acc.shape[0]}, got {x.shape[1]}x'
                f'{x.shape[0]} (frame {i})'
            )
        acc += x
    return np.clip(np.rint(acc / len(frames) * scale), 0, 65535).astype(np.uint16)


def save_reference_png(path: str | os.PathLike[str], reference: np.ndarray) -> Path:
    """Write a (H, W) uint16 reference as a 16-bit PNG, atomically (keeps ``.bak``)."""
    ref = np.asarray(reference)
    if ref.ndim != 2 or ref.dtype != np.uint16:
        raise ImageFormatError(
            f'expected a (H, W) uint16 reference, got {ref.dtype} {ref.shape}')
    ok, buf = cv2.imencode('.png', ref)
    if not ok:
        raise CalibrationError(f'expected to encode the reference PNG, got a failure for {path}')
    return atomic_write_bytes(path, buf.tobytes())


def save_projector_calibration(yaml_path: str | os.PathLike[str], projector: Projector,
                               reference: np.ndarray | None = None,
                               reference_name: str = 'reference.png') -> Projector:
    """Write the projector YAML (and the reference PNG beside it), both atomically with
    ``.bak`` copies of previous files. Returns the Projector as written (the reference path
    relative to the YAML's folder)."""
    yaml_path = Path(yaml_path)
    proj = projector
    if reference is not None:
        save_reference_png(yaml_path.parent / reference_name, reference)
        proj = replace(projector, reference=reference_name)
    save_projector(yaml_path, proj)
    return proj


def load_reference_png(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a reference PNG as (H, W) uint8 or uint16."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CalibrationError(f'expected a readable reference image, got {path}')
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype not in (np.uint8, np.uint16):
        raise ImageFormatError(f'expected an 8- or 16-bit reference, got {img.dtype}')
    return img
