"""Test helpers for board images: the degradations of a rendered board (lens blur, sensor
noise, the flood illuminator's uneven lighting) and the conversions to the streams' pixel
types (8-bit grey / RGB, dim 16-bit IR)."""

from __future__ import annotations

import math

import cv2
import numpy as np


def blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur (lens defocus), sigma in pixels; float32."""
    if sigma_px <= 0:
        return np.asarray(image, np.float32)
    return cv2.GaussianBlur(np.asarray(image, np.float32), (0, 0), sigma_px)


def add_noise(image: np.ndarray, sigma: float, seed: int | np.random.Generator = 0
              ) -> np.ndarray:
    """Additive Gaussian noise of standard deviation ``sigma`` (image units), clipped [0, 1]."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    img = np.asarray(image, np.float32)
    return np.clip(img + rng.normal(0.0, sigma, img.shape).astype(np.float32), 0.0, 1.0)


def uneven_lighting(image: np.ndarray, strength: float = 0.6,
                    centre: tuple[float, float] = (0.35, 0.4), sigma: float = 0.45,
                    gradient: tuple[float, float] = (0.15, -0.1)) -> np.ndarray:
    """Multiply by a flood-illuminator gain: a Gaussian hot spot at ``centre`` (fractions of
    the width / height) of width ``sigma`` (fraction of the diagonal) over a floor of
    ``1 - strength``, tilted by a linear ``gradient`` across the image. Max gain 1."""
    img = np.asarray(image, np.float32)
    h, w = img.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    diag = math.hypot(w, h)
    r2 = ((u - centre[0] * w) ** 2 + (v - centre[1] * h) ** 2) / (sigma * diag) ** 2
    gain = (1.0 - strength) + strength * np.exp(-0.5 * r2)
    gain *= 1.0 + gradient[0] * (u / w - 0.5) + gradient[1] * (v / h - 0.5)
    gain /= gain.max()
    if img.ndim == 3:
        gain = gain[..., None]
    return (img * gain).astype(np.float32)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """[0, 1] float to uint8 (rounded)."""
    return np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)


def to_uint16(image: np.ndarray, peak: int = 65535) -> np.ndarray:
    """[0, 1] float to uint16 with 1.0 at ``peak`` (e.g. 1023 for a dim 10-bit IR frame)."""
    return np.round(np.clip(image, 0.0, 1.0) * float(peak)).astype(np.uint16)


def to_rgb(image: np.ndarray, tint: tuple[float, float, float] = (1.0, 0.97, 0.9)) -> np.ndarray:
    """A grey [0, 1] render as an (H, W, 3) uint8 RGB image under slightly warm light."""
    img = np.asarray(image, np.float32)[..., None] * np.asarray(tint, np.float32)
    return to_uint8(img)

