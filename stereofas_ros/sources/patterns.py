"""The projector's dot patterns: the shipped real Orbbec Astra pattern, a generated one, or
any image file, at the IR stream resolution."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.errors import ConfigError

PATTERN_DIR = Path(__file__).resolve().parents[1] / 'data' / 'patterns'


def load_pattern(name: str, width: int, height: int, seed: int = 0) -> np.ndarray:
    """The projector's dot pattern at the IR resolution, float32 in [0, ~1] (dots ~1).

    'astra': the shipped real Orbbec Astra pattern (central 1280x800 window, area-resampled);
    'random': a generated pattern; anything else is a path to an image file.
    """
    if name == 'random':
        return _random_pattern(width, height, seed)
    path = PATTERN_DIR / 'astra' / 'astra_infinity.png' if name == 'astra' else Path(name)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise ConfigError(f'expected a readable pattern image, got {path}')
    if raw.ndim == 3:
        raw = raw[..., 0]
    img: np.ndarray = raw.astype(np.float32)
    h0, w0 = img.shape
    aspect = width / height
    # Crop the largest centred window of the target aspect, then resample.
    cw, ch = (w0, round(w0 / aspect)) if w0 / h0 < aspect else (round(h0 * aspect), h0)
    cw, ch = min(cw, w0), min(ch, h0)
    x0, y0 = (w0 - cw) // 2, (h0 - ch) // 2
    img = img[y0:y0 + ch, x0:x0 + cw]
    interp = cv2.INTER_AREA if cw >= width else cv2.INTER_CUBIC
    img = np.asarray(cv2.resize(img, (width, height), interpolation=interp), np.float32)
    img -= float(np.percentile(img, 1))
    img /= max(float(np.percentile(img, 99.5)), 1e-6)
    pattern: np.ndarray = np.clip(img, 0.0, 1.5).astype(np.float32)
    return pattern


def _random_pattern(width: int, height: int, seed: int) -> np.ndarray:
    """Random Gaussian dots (~0.08 per pixel), a brighter zero-order spot, vignetting."""
    rng = np.random.default_rng([seed, 7919])
    up = 4
    canvas = np.zeros((height * up, width * up), np.float32)
    n = int(0.08 * width * height)
    xs = rng.integers(0, width * up, n)
    ys = rng.integers(0, height * up, n)
    canvas[ys, xs] = rng.uniform(0.5, 1.0, n).astype(np.float32)
    blurred = np.asarray(cv2.GaussianBlur(canvas, (0, 0), 0.7 * up), np.float32)
    img = np.asarray(cv2.resize(blurred, (width, height), interpolation=cv2.INTER_AREA),
                     np.float32)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((xx - width / 2) / width) ** 2 + ((yy - height / 2) / height) ** 2
    img *= (1.0 - 0.6 * r2) * (1.0 + 0.8 * np.exp(-r2 / 0.002))
    return (img / max(float(np.percentile(img, 99.5)), 1e-6)).astype(np.float32)
