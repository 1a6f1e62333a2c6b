"""The synthetic sensors' exposure: from reflectance and depth to 8-bit images.

The IR exposure is set for the configured distance (a surface there at reflectance 1 gives
``ir_gain`` DN), light falls off as 1/z^2, the laser dots are ``SPECKLE_GAIN`` times the
flood, and every image gets ambient light and read noise. The noise comes from fixed
Gaussian fields drawn once per camera, cut at a per-frame random offset (cheap, and
deterministic in seed and frame index).
"""

from __future__ import annotations

import numpy as np

from stereofas_ros.sources.materials import WALL_ALBEDO
from stereofas_ros.sources.synthetic_config import SyntheticConfig

SPECKLE_GAIN = 1.6  # laser dots relative to the flood exposure
NOISE_PAD = 64  # px: the noise fields are this much larger than the images


def to_u8(img: np.ndarray) -> np.ndarray:
    """float DN to uint8, rounded and saturated."""
    return np.clip(img + 0.5, 0.0, 255.0).astype(np.uint8)


class Exposure:
    """Gains, ambient light and noise of the IR and RGB sensors for one config.

    ir_shape, rgb_shape: (H, W) of the IR and RGB images.
    """

    def __init__(self, config: SyntheticConfig, ir_shape: tuple[int, int],
                 rgb_shape: tuple[int, int]) -> None:
        self.config = config
        rng = np.random.default_rng([config.seed, 1])
        self._noise_ir = rng.standard_normal(
            (ir_shape[0] + NOISE_PAD, ir_shape[1] + NOISE_PAD)).astype(np.float32)
        self._noise_rgb = rng.standard_normal(
            (rgb_shape[0] + NOISE_PAD, rgb_shape[1] + NOISE_PAD, 3)).astype(np.float32)

    def lit(self, reflectance: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Reflectance x fall-off (the exposure is set for ``distance_m``), float32."""
        dist2 = np.float32(self.config.distance_m ** 2)
        lit: np.ndarray = reflectance * (dist2 / (z * z))
        return lit

    def ir_images(self, lit: np.ndarray, pattern: np.ndarray, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The flood IR and the speckle image (uint8) of a scene lit as :meth:`lit` says and
        carrying the dot ``pattern``; draws two noise offsets from ``rng``."""
        c = self.config
        gain = np.float32(c.ir_gain)
        ir = gain * lit + np.float32(c.ambient_dn)
        ir += np.float32(c.noise_dn) * self._noise(self._noise_ir, rng, lit.shape)
        speckle = (np.float32(SPECKLE_GAIN) * gain) * lit * pattern + np.float32(
            0.3 * c.ambient_dn)
        speckle += np.float32(c.noise_dn) * self._noise(self._noise_ir, rng, lit.shape)
        return to_u8(ir), to_u8(speckle)

    def rgb_image(self, albedo: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(Hc, Wc, 3) uint8 RGB of an (Hc, Wc, 3) albedo; draws one noise offset."""
        rgb = albedo * np.float32(0.85 * 255.0)
        rgb += np.float32(1.5 * self.config.noise_dn) * self._noise(self._noise_rgb, rng,
                                                                    rgb.shape)
        return to_u8(rgb)

    def ir_in_rgb(self, reflectance: np.ndarray, z: np.ndarray) -> np.ndarray:
        """The noise-free flood IR (uint8) of RGB pixels seeing ``reflectance`` at IR-frame
        depth z."""
        c = self.config
        dist2 = np.float32(c.distance_m ** 2)
        img = np.float32(c.ir_gain) * reflectance * (dist2 / (z * z)) + np.float32(
            c.ambient_dn)
        return to_u8(img)

    def reference(self, pattern: np.ndarray) -> np.ndarray:
        """(H, W) uint16: the speckle image of a white wall at z0, noise-free (as if averaged
        over many frames). Units: the 8-bit stream's DN x 128 (no saturation)."""
        c = self.config
        img = SPECKLE_GAIN * c.ir_gain * WALL_ALBEDO * pattern + 0.3 * c.ambient_dn
        return np.clip(np.rint(img * 128.0), 0, 65535).astype(np.uint16)

    @staticmethod
    def _noise(base: np.ndarray, rng: np.random.Generator, shape: tuple[int, ...]
               ) -> np.ndarray:
        oy, ox = rng.integers(0, NOISE_PAD, 2)
        return base[oy:oy + shape[0], ox:ox + shape[1]]
