"""Rectified stereo pairs of known disparity for the binocular tests and bench: a generated
textured pair (a slanted background plane and a box in front of it), the real Middlebury 2014
Motorcycle pair that scikit-image ships, OpenCV's SGBM with the common settings, and the
scores (density, bad > 1 px, bad > 2 px) of a disparity map against the truth."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

PLANE = (0.03, 0.02, 9.3)  # background plane d = a u + b v + c (left pixels)
BOX = (130, 230, 60, 180, 27.6)  # u0, u1, v0, v1, disparity of the fronto-parallel box
PLANE_ROWS = slice(20, 50)  # a part of the plane far from the box and the left edge
PLANE_COLS = slice(60, 300)
BOX_ROWS = slice(80, 160)  # the inside of the box, a block away from its edges
BOX_COLS = slice(150, 210)


def textured_pair(seed: int = 0, h: int = 240, w: int = 320
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left uint8, right uint8, true disparity float32 of the left view, NaN where its
    match lies outside the right image): band-limited noise texture (Gaussian-blurred white
    noise, sigma 1.2 px), the right view resampled (cubic) at the exact sub-pixel match of
    every pixel, 1 DN of sensor noise on each view; the box occludes the plane in one view."""
    rng = np.random.default_rng(seed)

    def texture() -> np.ndarray:
        n = cv2.GaussianBlur(rng.normal(0, 1, (h, w + 64)).astype(np.float32), (0, 0), 1.2)
        return n / n.std()

    bg, fg = texture(), texture()
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
    a, b, c = PLANE
    u0, u1, v0, v1, d_box = BOX
    in_box = (uu >= u0) & (uu < u1) & (vv >= v0) & (vv < v1)
    truth = np.where(in_box, np.float32(d_box), a * uu + b * vv + c).astype(np.float32)
    left = np.where(in_box, fg[:, :w], bg[:, :w])
    # right pixel u_r sees the plane at left u = (u_r + b v + c) / (1 - a), the box at u_r + d
    right = cv2.remap(bg, (uu + b * vv + c) / (1 - a), vv, cv2.INTER_CUBIC)
    box_r = (uu + d_box >= u0) & (uu + d_box < u1) & (vv >= v0) & (vv < v1)
    right = np.where(box_r, cv2.remap(fg, uu + d_box, vv, cv2.INTER_CUBIC), right)
    truth[uu - truth < 0] = np.nan

    def to8(x: np.ndarray) -> np.ndarray:
        return np.clip(128 + 40 * x + rng.normal(0, 1.0, x.shape), 0, 255).astype(np.uint8)

    return to8(left), to8(right), truth


def motorcycle(scale: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Middlebury 2014 Motorcycle as scikit-image ships it (741 x 500, a quarter of the
    original), in grey, down-sampled ``scale`` times more (area mean; the disparity / scale,
    NaN where a block has no truth): (left, right uint8, truth float32 NaN = none)."""
    from skimage import data  # test / bench dependency (requirements/test.txt)

    left, right, truth = data.stereo_motorcycle()
    left, right = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (left, right))
    truth = np.where(np.isfinite(truth), truth, np.nan).astype(np.float32)
    if scale > 1:
        size = (left.shape[1] // scale, left.shape[0] // scale)
        left, right = (cv2.resize(x, size, interpolation=cv2.INTER_AREA) for x in (left, right))
        h, w = size[1] * scale, size[0] * scale
        truth = truth[:h, :w].reshape(size[1], scale, size[0], scale).mean(axis=(1, 3)) / scale
    return left, right, truth


def common_sgbm(left: np.ndarray, right: np.ndarray, num_disparities: int,
                block: int = 5) -> np.ndarray:
    """OpenCV's SGBM with the common settings (3-way, block 5, P1 = 8 * 3 * block^2,
    P2 = 32 * 3 * block^2, uniqueness 10, speckle window 100 / range 2, the rest defaults):
    disparity float32 px, NaN where it gives none."""
    sgbm = cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num_disparities, blockSize=block,
        P1=8 * 3 * block * block, P2=32 * 3 * block * block, uniquenessRatio=10,
        speckleWindowSize=100, speckleRange=2, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    d16 = sgbm.compute(left, right)
    d = d16.astype(np.float32) / 16.0
    d[d16 < 0] = np.nan
    return d


@dataclass(frozen=True)
class Scores:
    """density: valid estimates / pixels with truth; bad1, bad2: of those valid estimates
    with truth, the fraction off by more than 1 and 2 px."""

    density: float
    bad1: float
    bad2: float


def scores(disparity: np.ndarray, truth: np.ndarray) -> Scores:
    has_truth = np.isfinite(truth)
    valid = np.isfinite(disparity) & has_truth
    err = np.abs(disparity[valid] - truth[valid])
    return Scores(float(valid.sum() / has_truth.sum()), float(np.mean(err > 1.0)),
                  float(np.mean(err > 2.0)))
