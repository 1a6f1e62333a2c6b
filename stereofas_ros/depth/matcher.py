"""Depth from the laser speckle image: the matcher (:func:`match_disparity`) and monocular
depth against the reference at z0 (:class:`SpeckleDepth`). (Binocular depth from two
rectified IR views is in :mod:`.binocular`; its ``'speckle'`` method runs this matcher.)

Pure numpy + OpenCV: no rclpy, no ``*_msgs``.

Conventions (DESIGN.md; the formulas are in :mod:`.geometry`). As a stereo pair: left =
scene, right = reference, and a scene pixel ``u`` matches the reference at ``u - d``.

The matcher (:func:`match_disparity`) works coarse to fine; the disparity field lives on
the half-resolution grid (pyrDown's: half-resolution pixel i is full-resolution pixel 2 i)
and is up-sampled (pyrUp) once, at the end:

1. prefilter (:mod:`.prefilter`): a light Gaussian blur, then local mean /
   standard-deviation normalisation (removes uneven IR brightness: the zero-order spot, skin
   vs background reflectance, fall-off with distance) and a vertical high-pass; the local
   standard deviation is also the texture measure. The speckle reference (a wall's sharp
   dots) is blurred a little more first, to sit between sharp surfaces and skin, whose
   dots sub-surface scattering blurs (``REFERENCE_BLUR_PX``);
2. coarse search (:mod:`.coarse`): SAD block matching (cv2.StereoBM) at half resolution
   (at quarter resolution from 1024 px wide, with a ``min_disparity`` divisible by 4: the
   coarse grid stays ~320 px wide or more, fine enough for a face at 1 m) over the whole
   disparity range (a negative ``min_disparity`` covers surfaces farther than z0; both
   images are padded on the left so that StereoBM matches every column), with its
   uniqueness and speckle filters; pixels it rejects are filled from the accepted ones
   around them (normalised convolution over a Gaussian pyramid), then one Lucas-Kanade
   step at that resolution; after a quarter-resolution search, first one round of
   slanted-plane propagation along rows (each pixel may adopt a neighbour's plane where
   that matches better: the quarter-resolution block is wide and errs near depth edges)
   and after it one Lucas-Kanade step at half resolution;
3. sub-pixel refinement (:mod:`.refine`, :mod:`.warp`): two 1-D Lucas-Kanade steps on the
   full-resolution normalised images with a per-pixel warp of the reference (sampled from a
   cubic up-sampling, so sub-pixel shifts are not biased towards integers; its gradient by
   a 5-tap derivative, exact enough on the fine speckle that a step is a full Gauss-Newton
   step) and Gaussian-weighted windows whose sums are taken on the half-resolution grid;
   the second step estimates each window's disparity (the windowed mean plus the
   increment) except at depth edges;
4. validity, on the half-resolution grid (:mod:`.refine`, :mod:`.filters`): texture
   threshold, the normalised matching residual of the refined disparity, convergence of the
   refinement, left-right consistency (as an ordering test: pixels whose reference column is
   claimed by a nearer surface are in the projector's shadow), a speckle filter, depth edges
   (where the windows straddle two surfaces), the disparity range and the [min_depth,
   max_depth] clamp; a full-resolution pixel takes the validity of its half-resolution
   pixel, and its disparity is interpolated from valid ones only.

Everything that depends only on the reference (its prefiltered, half-resolution and
up-sampled images) is computed once, when the reference is set; per-frame work arrays are
reused from frame to frame (per thread: :mod:`.scratch`).

Threads: ``MatcherConfig.threads > 1`` splits the refinement into horizontal bands (with an
overlap, :mod:`.bands`) matched in a thread pool (the prefilter and the coarse search are
whole-image calls that OpenCV parallelises itself); OpenCV and numpy release the GIL. The
result does not depend on the number of threads.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereofas_ros.camera import Projector
from stereofas_ros.depth.bands import band_halo, half_rows, split_bands, thread_pool
from stereofas_ros.depth.coarse import coarse_level, coarse_search
from stereofas_ros.depth.config import MatcherConfig
from stereofas_ros.depth.filters import filter_half
from stereofas_ros.depth.geometry import (
    check_geometry,
    depth_from_disparity,
)
from stereofas_ros.depth.prefilter import (
    REFERENCE_BLUR_PX,
    PreparedImage,
    check_image,
    prefilter_into,
    prepare_image,
)
from stereofas_ros.depth.refine import refine_band
from stereofas_ros.depth.scratch import as_mask, const_array, thread_scratch
from stereofas_ros.errors import ImageFormatError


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


def _match_half(left: np.ndarray, right: PreparedImage, config: MatcherConfig,
                mirrored: bool, limits: tuple[float, float] = (-math.inf, math.inf)
                ) -> tuple[np.ndarray, np.ndarray]:
    """The matcher on the half-resolution grid the disparity lives on: (disparity in
    full-resolution pixels, valid), scratch arrays. Invalid pixels hold the mean of their
    valid neighbours (so that up-sampling does not bleed invalid values into valid pixels).
    ``limits``: a further range of valid disparities (px)."""
    left = check_image(left, 'speckle image')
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
    ws = thread_scratch()
    norm, var = prefilter_into(left, config.prefilter, ws)
    var_h = ws('m_var_h', ((h + 1) // 2, (w + 1) // 2))  # + NORM_EPS, see refine_band
    np.copyto(var_h, var[::2, ::2])  # (the refinement reuses var's array)
    level = coarse_level(right, config)
    lh, lc, dc, okc = coarse_search(norm, right, config, level, ws)
    bands = split_bands(h, config.threads, band_halo(config, level), 1 << level)
    if len(bands) == 1:
        dh, ok = refine_band(norm, lh, lc, dc, okc, var_h, right, config, level,
                             bands[0][0], limits)
    else:
        dh_all = ws('m_dh', lh.shape)
        ok_all = ws('m_ok', lh.shape, bool)

        def run(band: tuple[slice, slice]) -> None:
            rows, keep = band
            d, v = refine_band(norm, lh, lc, dc, okc, var_h, right, config, level, rows,
                               limits)
            keep_h = half_rows(keep)
            k = slice(keep_h.start - rows.start // 2, keep_h.stop - rows.start // 2)
            dh_all[keep_h] = d[k]
            ok_all[keep_h] = v[k]

        list(thread_pool(len(bands)).map(run, bands))
        dh, ok = dh_all, ok_all
    return filter_half(dh, ok, config, mirrored, ws)


def _full(x: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A half-resolution field up-sampled to full resolution (pyrUp), a new array."""
    return cv2.pyrUp(x, dstsize=(shape[1], shape[0]), dst=np.empty(shape, x.dtype))


def _full_mask(ok: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A half-resolution mask up-sampled to full resolution (nearest), a new array."""
    out = np.empty(shape, bool)
    cv2.resize(as_mask(ok), (shape[1], shape[0]), dst=as_mask(out),
               interpolation=cv2.INTER_NEAREST)
    return out


def _full_disparity(dh: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The half-resolution disparity up-sampled to ``valid``'s full resolution, NaN where
    not valid (a new array)."""
    disp = _full(dh, valid.shape)
    cv2.copyTo(const_array(disp.shape, np.float32, np.nan), as_mask(~valid), disp)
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



def focal_of(fx: float | object) -> float:
    """The focal length (px) of a number or of anything with ``intrinsics.fx`` (a model)."""
    value = getattr(getattr(fx, 'intrinsics', None), 'fx', fx)
    if not isinstance(value, (int, float, np.floating, np.integer)):
        raise ImageFormatError(f'expected a focal length or a camera model, got {fx!r}')
    return float(value)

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
        fx_val = focal_of(fx)
        check_geometry(fx_val, projector.baseline_m, projector.z0_m)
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
        self._ref = prepare_image(reference, self.config, 'reference', REFERENCE_BLUR_PX)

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
        # z in millimetres, on the half-resolution grid (z is smooth in d: up-sampling z or
        # d first differs by ~0.01 mm); positive and finite: d is in range or a fill
        ws = thread_scratch()
        z_mm = depth_from_disparity(dh, self.fx, self.projector.baseline_m, z0, scale=1000.0,
                                    out=ws('rb_t', dh.shape))
        z_full = cv2.pyrUp(z_mm, dstsize=(shape[1], shape[0]), dst=ws('pf_x', shape))  # free
        depth_mm = cv2.multiply(z_full, as_mask(valid), dtype=cv2.CV_16U)
        return DepthResult(depth_mm, None, valid, disparity_half=dh.copy())
