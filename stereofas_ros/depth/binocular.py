"""Binocular depth from two rectified IR views (:class:`BinocularDepth`): semi-global matching
(:func:`sgbm_disparity`, OpenCV's StereoSGBM) or the speckle matcher, chosen by
``MatcherConfig.binocular_method``.

The semi-global path (``'sgbm'``, the default):

1. both views to 8 bits on one scale (uint16: stretched by the pair's common maximum), padded
   on the left by the search range so that every column is matched (SGBM leaves its first
   ``max_disparity`` columns without a result; a pixel whose match lies left of the right
   image then matches the padding and the checks below reject it);
2. StereoSGBM, MODE_SGBM_3WAY, block ``block_size``, P1 = 8 block^2, P2 = 32 block^2 (the
   single-channel rule of OpenCV's documentation), preFilterCap 63, its uniqueness test at
   ``uniqueness_ratio``; its own sub-pixel step (a parabola through the aggregated costs);
3. the disparity of the right view too (the same matcher on the mirrored pair) and a
   left-right check: a left pixel is kept only where the right view's disparity at its match
   agrees within ``lr_check`` px (occlusions and mismatches fail it; SGBM's own approximate
   check, ``disp12MaxDiff``, costs half the time but keeps more wrong pixels: on Motorcycle
   92 % dense with 8.4 % off by over 1 px, against 89 % and 6.7 %);
4. sub-pixel refinement (``subpixel``): one Lucas-Kanade step along rows on the locally
   normalised views (mean and standard deviation over a Gaussian of sigma
   ``block_size / 2.5``, the window of the step too), kept where it lowers the windowed
   squared residual and moves the disparity by under half a pixel: SGBM's parabola is biased
   towards whole pixels (on a box at d = 27.6 px of a generated pair: 0.19 px RMS, 0.07 after);
5. the speckle filter (``speckle_window`` px, ``speckle_range`` px; full resolution) and
   the disparity and [min_depth, max_depth] ranges.

``texture_threshold`` and ``max_residual`` are the speckle matcher's: semi-global
aggregation carries the disparity across weakly textured regions, where the left-right check
judges it (a 1 DN texture threshold removed 4 % of the Motorcycle pixels and did not lower
the bad rate of the rest).

Pure numpy + OpenCV: no rclpy, no ``*_msgs``.
"""

from __future__ import annotations

import cv2
import numpy as np

from stereofas_ros.depth.config import MatcherConfig
from stereofas_ros.depth.geometry import depth_from_disparity_binocular, depth_to_mm
from stereofas_ros.depth.matcher import DepthResult, focal_of, match_disparity
from stereofas_ros.depth.prefilter import check_image, prepare_image
from stereofas_ros.errors import ImageFormatError

_PREFILTER_CAP = 63  # SGBM's clip of its x-derivative prefilter (its largest)
_MAX_STEP_PX = 0.5  # the refinement may move SGBM's disparity by less than this
_INVALID = -32768  # int16 marker of an invalid disparity (x 16) for cv2.filterSpeckles
_WINDOW_PER_BLOCK = 2.5  # block size / the refinement's Gaussian sigma (5 px -> 2 px)
_NORM_EPS = 4.0  # DN^2 added to the local variance of the refinement's normalisation


def check_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two views as arrays, checked to be (H, W) uint8 / uint16 of one size
    (:class:`ImageFormatError`)."""
    left = check_image(left, 'left image')
    right = check_image(right, 'right image')
    if left.shape != right.shape:
        raise ImageFormatError(
            f'expected left and right images of one size, got {left.shape[::-1]} and'
            f' {right.shape[::-1]}')
    return left, right


def sgbm_matcher(config: MatcherConfig) -> cv2.StereoSGBM:
    """The StereoSGBM of ``config`` (3-way; speckle filter and left-right check off: they
    are applied by :func:`sgbm_disparity`)."""
    bs = config.block_size
    return cv2.StereoSGBM_create(
        minDisparity=config.min_disparity, numDisparities=config.num_disparities,
        blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs, disp12MaxDiff=-1,
        preFilterCap=_PREFILTER_CAP, uniquenessRatio=int(config.uniqueness_ratio),
        speckleWindowSize=0, speckleRange=0, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def _to_u8_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both views as uint8 on one scale (uint16: stretched by their common maximum)."""
    if left.dtype == np.uint8 and right.dtype == np.uint8:
        return left, right
    top = max(int(left.max()), int(right.max()), 1)
    return (cv2.convertScaleAbs(left, alpha=255.0 / top),
            cv2.convertScaleAbs(right, alpha=255.0 / top))


def _raw_disparity(sgbm: cv2.StereoSGBM, left: np.ndarray, right: np.ndarray, pad: int
                   ) -> np.ndarray:
    """SGBM's disparity of ``left`` (float32 px, NaN where it gave none), every column
    matched: both images padded on the left by ``pad`` px (mirrored)."""
    if pad:
        left = cv2.copyMakeBorder(left, 0, 0, pad, 0, cv2.BORDER_REFLECT_101)
        right = cv2.copyMakeBorder(right, 0, 0, pad, 0, cv2.BORDER_REFLECT_101)
    d16 = sgbm.compute(left, right)[:, pad:]
    d = d16.astype(np.float32) * np.float32(1.0 / 16.0)
    d[d16 < sgbm.getMinDisparity() * 16] = np.nan
    return d


def _left_right_check(d_left: np.ndarray, d_right: np.ndarray, tol: float) -> np.ndarray:
    """True where the right view's disparity at a left pixel's match (u - d) is within
    ``tol`` px of the left pixel's and the match lies inside the right image."""
    h, w = d_left.shape
    u = np.arange(w, dtype=np.float32)[None, :]
    col = np.rint(u - np.nan_to_num(d_left, nan=np.inf, posinf=np.inf))
    inside = (col >= 0) & (col <= w - 1)
    idx = np.where(inside, col, 0).astype(np.intp)
    dr = np.take_along_axis(d_right, idx, axis=1)
    with np.errstate(invalid='ignore'):
        return inside & (np.abs(dr - d_left) <= tol)


def _normalized(img: np.ndarray, sigma: float) -> np.ndarray:
    """``img`` less its local mean, over its local standard deviation (Gaussian of
    ``sigma``): matching by it is blind to the two views' gain and offset differences."""
    mean = cv2.GaussianBlur(img, (0, 0), sigma)
    var = cv2.GaussianBlur(img * img, (0, 0), sigma) - mean * mean
    return (img - mean) / np.sqrt(np.maximum(var, 0.0) + np.float32(_NORM_EPS))


def _refine(left: np.ndarray, right: np.ndarray, d: np.ndarray, valid: np.ndarray,
            sigma: float) -> np.ndarray:
    """One windowed 1-D Lucas-Kanade step of ``d`` (left u <-> right u - d) on the locally
    normalised uint8 views, kept where it lowers the windowed squared residual and moves d
    by less than _MAX_STEP_PX."""
    h, w = d.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ln = _normalized(left.astype(np.float32), sigma)
    rn = _normalized(right.astype(np.float32), sigma)
    gx = cv2.Sobel(rn, cv2.CV_32F, 1, 0, ksize=3, scale=1.0 / 8.0)
    d0 = np.where(valid, d, 0.0).astype(np.float32)

    def warp(img: np.ndarray, disp: np.ndarray) -> np.ndarray:
        return cv2.remap(img, xx - disp, yy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)

    def window(x: np.ndarray) -> np.ndarray:
        return cv2.GaussianBlur(x, (0, 0), sigma)

    r = warp(rn, d0) - ln
    g = warp(gx, d0)
    step = window(g * r) / np.maximum(window(g * g), np.float32(1e-6))
    d1 = d0 + step
    r1 = warp(rn, d1) - ln
    better = (window(r1 * r1) < window(r * r)) & (np.abs(step) < _MAX_STEP_PX) & valid
    return np.where(better, d1, d).astype(np.float32)


def _speckle_filter(d: np.ndarray, valid: np.ndarray, config: MatcherConfig) -> np.ndarray:
    """``valid`` less the small regions that stand out (cv2.filterSpeckles)."""
    if config.speckle_window <= 0:
        return valid
    d16 = np.where(valid, np.rint(d * 16.0), _INVALID).astype(np.int16)
    cv2.filterSpeckles(d16, _INVALID, config.speckle_window,
                       max(int(round(config.speckle_range * 16)), 1))
    return valid & (d16 != _INVALID)


def sgbm_disparity(left: np.ndarray, right: np.ndarray, config: MatcherConfig | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Disparity of a rectified pair by semi-global matching (left u <-> right u - d).

    left, right: (H, W) uint8 or uint16 of one size. Returns (disparity float32 px with NaN
    where invalid, valid bool), both (H, W). See the module notes for the steps.
    """
    config = config or MatcherConfig(block_size=5, min_disparity=0, num_disparities=128)
    config.validate()
    left, right = check_pair(left, right)
    h, w = left.shape
    if h < config.block_size or w <= config.num_disparities + config.block_size:
        raise ImageFormatError(
            f'expected an image larger than the search window, got {w}x{h} for block'
            f' {config.block_size} and {config.num_disparities} disparities')
    l8, r8 = _to_u8_pair(left, right)
    sgbm = sgbm_matcher(config)
    pad = max(0, config.max_disparity + config.block_size // 2)
    d = _raw_disparity(sgbm, l8, r8, pad)
    valid = np.isfinite(d)
    if config.lr_check >= 0:
        d_right = cv2.flip(_raw_disparity(sgbm, cv2.flip(r8, 1), cv2.flip(l8, 1), pad), 1)
        valid &= _left_right_check(d, d_right, config.lr_check)
    if config.subpixel:
        d = _refine(l8, r8, d, valid, config.block_size / _WINDOW_PER_BLOCK)
    valid = _speckle_filter(d, valid, config)
    with np.errstate(invalid='ignore'):
        valid &= (d >= config.min_disparity - 0.5) & (d <= config.max_disparity + 0.5)
    d[~valid] = np.nan
    return d, valid


class BinocularDepth:
    """Depth from two rectified IR views: ``z = f B / (d + doffs)``.

    The config's disparity range applies to d (left u <-> right u - d); the default
    binocular config is semi-global matching with block 5 over 0..127.
    ``config.binocular_method`` picks the matcher: ``'sgbm'`` (:func:`sgbm_disparity`) or
    ``'speckle'`` (:func:`match_disparity`, the monocular matcher with the right view as
    its reference).
    """

    def __init__(self, fx: float | object, baseline_m: float, doffs: float = 0.0,
                 config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig(block_size=5, min_disparity=0,
                                              num_disparities=128)
        self.config.validate()
        self.fx = focal_of(fx)
        depth_from_disparity_binocular(0.0, self.fx, baseline_m, doffs)  # validates
        self.baseline_m = baseline_m
        self.doffs = float(doffs)

    def disparity(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(disparity float32 px, NaN where invalid; valid bool) of a rectified pair."""
        if self.config.binocular_method == 'sgbm':
            return sgbm_disparity(left, right, self.config)
        left, right = check_pair(left, right)
        return match_disparity(left, prepare_image(right, self.config, 'right image'),
                               self.config)

    def compute(self, left: np.ndarray, right: np.ndarray) -> DepthResult:
        disp, valid = self.disparity(left, right)
        z = depth_from_disparity_binocular(np.where(valid, disp, np.nan), self.fx,
                                           self.baseline_m, self.doffs)
        depth_mm = depth_to_mm(z, self.config.min_depth_m, self.config.max_depth_m)
        valid &= depth_mm > 0
        disp[~valid] = np.nan
        return DepthResult(depth_mm, disp, valid)
