"""The coarse search: SAD block matching (cv2.StereoBM) over the whole disparity range at
quarter or half resolution, its rejected pixels filled from the accepted ones around them."""

from __future__ import annotations

import cv2
import numpy as np

from stereofas_ros.depth.config import MatcherConfig
from stereofas_ros.depth.prefilter import PreparedImage, to_u8
from stereofas_ros.depth.scratch import Scratch, as_mask
from stereofas_ros.errors import ImageFormatError

_BM_CAP = 31  # coarse StereoBM prefilter cap (<= 31 takes its fast 16-bit path)


def coarse_level(right: PreparedImage, config: MatcherConfig) -> int:
    """The pyramid level of the coarse search: 1 (half resolution) or, for images prepared
    with a quarter-resolution level (from 1024 px wide, see :func:`prepare_image`) whose
    disparity range allows it, 2. Either way the coarse grid is some 320 px wide or more:
    on a coarser one (640 px images at quarter resolution: 160 px) the speckle is a pixel
    or two across, too fine for that grid, and a SAD block covers 36 px or more of the full
    image, most of a face at 1 m (~43 x 71 px through the paper's IR camera): blocks there
    mix the face with the wall behind it, and on blurred skin the quarter-resolution dots
    have too little contrast to tell candidates apart (measured: up to a third of such a
    face wrong by more than 1 px, or lost)."""
    return 2 if right.quarter is not None and config.min_disparity % 4 == 0 else 1


def _seed_fill(d: np.ndarray, v: np.ndarray, ws: Scratch, levels: int = 4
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
            cv2.copyTo(fill, as_mask(np.logical_not(v, out=ws('sf_inv', shape, bool))), out)
        else:
            empty = cv2.compare(den[k], 1e-3, cv2.CMP_LE)
            cv2.copyTo(up_n, empty, num[k])
            cv2.copyTo(up_d, empty, den[k])
    has = ws('sf_has', shape, bool)
    has.fill(True)
    return out, has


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


def coarse_search(left_norm: np.ndarray, right: PreparedImage, config: MatcherConfig,
                  level: int, ws: Scratch
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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
        if right.quarter_u8 is None:
            raise ImageFormatError('expected a reference prepared at quarter resolution,'
                                   ' got none')
        ref_u8, scale = right.quarter_u8, right.quarter_scale
    shape = lc.shape
    block = config.block_size
    # the matcher keeps its work buffers between calls: one per thread and setting
    key = ('bm', level, block, config.num_disparities, config.min_disparity,
           config.uniqueness_ratio, config.speckle_window, config.speckle_range)
    bm = ws.cached(key, lambda: _coarse_matcher(config, level, block))
    l8 = to_u8(lc, scale, ws('co_u8', shape, np.uint8))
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
