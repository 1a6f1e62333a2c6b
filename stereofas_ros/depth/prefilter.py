"""The prefilter (local normalisation and a vertical high-pass), its kernels, and the
right / reference image prepared once for matching (:class:`PreparedImage`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from stereofas_ros.depth.config import MatcherConfig
from stereofas_ros.depth.scratch import Scratch
from stereofas_ros.depth.warp import Warper
from stereofas_ros.errors import ImageFormatError

# px, Gaussian blur before normalisation (band-limits sharp dots). 0.7 px before the
# paper's IR camera (~19 % shorter focal: finer speckle in pixels): at 0.3 px the dots keep
# more of their fine structure for the refinement to lock on to (live skin at 1.0 m, frames
# 0-33, with REFERENCE_BLUR_PX: 95.8-99.3 % of the face within 1 % at 0.7 px, 99.5-100 % at
# 0.3 px)
_PRE_SIGMA = 0.3
_NORM_SIGMA = 0.8  # px, Gaussian scale of the local mean / std normalisation
_VHP_SIGMA = 2.0  # px, vertical scale of the column-wise high-pass after normalisation
NORM_EPS = 0.25
"""DN^2, keeps the normalisation finite on flat, dark areas (the local variance the
prefilter hands on includes it)."""
_QUARTER_MIN_WIDTH = 1024  # from this width the coarse search runs at quarter resolution
REFERENCE_BLUR_PX = 0.7
"""Gaussian blur (sigma, px) that :class:`~stereofas_ros.depth.matcher.SpeckleDepth` gives
its reference before the prefilter. The reference is a wall's sharp dots; skin (and a
silicone mask) scatters the laser under the surface and blurs its dots (the synthetic
camera: 0.9 px, 0.6 px), and matching blurred dots against sharp ones leaves a windowed
residual that is not a shift but moves the sub-pixel estimate at random (on live skin at
1.0 m with the face's 960 nm features taken out, the disparity error SD fell from 0.067 to
0.034 px with the reference blurred as much as the skin). 0.7 px sits between the sharp
surfaces (paper, screen, resin, walls) and skin: sigma^2 differs by at most 0.5 px^2 either
way. (Not for binocular matching: both views see the same surface.)"""


def ksize(sigma: float) -> int:
    """The odd Gaussian kernel size used for ``sigma`` (px): 2 round(2 sigma) + 1."""
    return 2 * int(round(2.0 * sigma)) + 1


def gauss(x: np.ndarray, sigma: float, dst: np.ndarray | None = None) -> np.ndarray:
    """Gaussian blur of ``x`` with sigma px (kernel :func:`ksize`), into ``dst`` if given."""
    k = ksize(sigma)
    return cv2.GaussianBlur(x, (k, k), sigma, dst=dst)


def check_image(img: np.ndarray, name: str) -> np.ndarray:
    """``img`` as an array, checked to be (H, W) uint8 or uint16 (:class:`ImageFormatError`
    naming it ``name``)."""
    img = np.asarray(img)
    if img.ndim != 2:
        raise ImageFormatError(f'expected a 2-D (H, W) {name}, got shape {img.shape}')
    if img.dtype not in (np.uint8, np.uint16):
        raise ImageFormatError(f'expected a uint8 or uint16 {name}, got {img.dtype}')
    return img


def as_float_dn(img: np.ndarray, name: str = 'image') -> np.ndarray:
    """(H, W) uint8 or uint16 to float32 in 8-bit DN (uint16 is taken as DN x 256; the
    matching itself does not depend on the scale, only the texture threshold does)."""
    img = check_image(img, name)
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
    n, v = prefilter_into(img_dn, mode, None)
    if mode == 'none':
        return n, v
    return n, np.maximum(v - np.float32(NORM_EPS), np.float32(0.0), out=v)


def prefilter_into(img_dn: np.ndarray, mode: str, ws: Scratch | None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`prefilter`, in scratch arrays if ``ws`` is given; img_dn may also be the raw
    uint8 / uint16 image. Returns (normalised image, local variance + NORM_EPS) ('none':
    the variance itself). Its other scratch arrays (pf_x, pf_t, pf_n) are free when it
    returns: the refinement reuses them (and pf_v once the variance is copied), which keeps
    a frame's working set smaller (measured: 4-8 % faster at 640x400)."""
    shape = img_dn.shape

    def buf(name: str) -> np.ndarray | None:
        return None if ws is None else ws(name, shape)

    if img_dn.dtype == np.float32:
        x = gauss(img_dn, _PRE_SIGMA, dst=buf('pf_x'))
    else:  # the raw uint8 / uint16 image: the conversion to DN folded into the blur
        k = _gauss_kernel(_PRE_SIGMA)
        ky = k if img_dn.dtype == np.uint8 else k * np.float32(1.0 / 256.0)
        x = cv2.sepFilter2D(img_dn, cv2.CV_32F, k, ky, dst=buf('pf_x'))
    m = gauss(x, _NORM_SIGMA, dst=buf('pf_m'))
    # var + eps = G(x^2) - m^2 + eps (can be a hair below eps from rounding: harmless)
    v = gauss(cv2.multiply(x, x, dst=buf('pf_v')), _NORM_SIGMA, dst=buf('pf_v'))
    v = cv2.addWeighted(v, 1.0, cv2.multiply(m, m, dst=buf('pf_t')), -1.0, NORM_EPS, dst=v)
    if mode == 'none':
        var = np.maximum(v - np.float32(NORM_EPS), np.float32(0.0))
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
        _KERNELS[key] = cv2.getGaussianKernel(ksize(sigma), sigma, cv2.CV_32F)
    return _KERNELS[key]


def _vhp_kernel() -> np.ndarray:
    """delta - Gaussian(_VHP_SIGMA): the column-wise high-pass as one filter."""
    key = ('vhp', _VHP_SIGMA)
    if key not in _KERNELS:
        k = -cv2.getGaussianKernel(ksize(_VHP_SIGMA), _VHP_SIGMA, cv2.CV_32F)
        k[len(k) // 2] += 1.0
        _KERNELS[key] = k
    return _KERNELS[key]


_ONE = np.ones((1, 1), np.float32)


def to_u8(n: np.ndarray, scale: float, out: np.ndarray | None = None) -> np.ndarray:
    """``n * scale + 128`` rounded and saturated to uint8."""
    return cv2.addWeighted(n, scale, n, 0.0, 128.0, dst=out, dtype=cv2.CV_8U)


@dataclass
class PreparedImage:
    """A right / reference image prepared once for :func:`match_disparity`."""

    shape: tuple[int, int]
    norm: np.ndarray
    full: Warper = field(repr=False)
    half: Warper = field(repr=False)
    half_u8: np.ndarray = field(repr=False)
    u8_scale: float = 40.0
    quarter: Warper | None = field(default=None, repr=False)  # large images only
    quarter_u8: np.ndarray | None = field(default=None, repr=False)
    quarter_scale: float = 40.0


def prepare_image(img: np.ndarray, config: MatcherConfig | None = None,
                  name: str = 'reference', blur_px: float = 0.0) -> PreparedImage:
    """Prefilter and up-sample a right / reference image (uint8 or uint16, (H, W)).

    blur_px: a Gaussian blur (sigma, px) of the image before the prefilter (see
    :data:`REFERENCE_BLUR_PX`); 0 = none."""
    config = config or MatcherConfig()
    dn = as_float_dn(img, name)
    if blur_px > 0:
        dn = gauss(dn, blur_px, dst=dn)
    norm, _ = prefilter(dn, config.prefilter)
    half = cv2.pyrDown(norm)
    scale = _u8_scale(half)
    prepared = PreparedImage(norm.shape, norm, Warper(norm), Warper(half),
                             to_u8(half, scale), scale)
    if norm.shape[1] >= _QUARTER_MIN_WIDTH:
        quarter = cv2.pyrDown(half)
        q_scale = _u8_scale(quarter)
        prepared.quarter = Warper(quarter)
        prepared.quarter_u8 = to_u8(quarter, q_scale)
        prepared.quarter_scale = q_scale
    return prepared


def _u8_scale(img: np.ndarray) -> float:
    sd = float(np.std(img))
    return 40.0 / sd if sd > 1e-6 else 40.0
