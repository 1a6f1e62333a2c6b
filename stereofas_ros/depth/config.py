"""The matcher's parameters (:class:`MatcherConfig`) and their checks."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from stereofas_ros.errors import ConfigError

PREFILTERS = ('normalize', 'none')
"""The values of :attr:`MatcherConfig.prefilter`."""

BINOCULAR_METHODS = ('sgbm', 'speckle')
"""The values of :attr:`MatcherConfig.binocular_method`."""


@dataclass(frozen=True)
class MatcherConfig:
    """Parameters of :func:`match_disparity` (disparities in full-resolution pixels).

    block_size: matching window (odd, 5..31 px). The coarse SAD search uses this block at
        its resolution; the sub-pixel refinement uses a Gaussian window of sigma
        ``block_size / 4.4`` at full resolution.
    min_disparity, num_disparities: searched range ``[min, min + num)``; num a positive
        multiple of 32 (a multiple of 16 at half resolution). The default -32..63 covers
        0.19 m to infinity on the default rig (f b = 18.1 px m, z0 = 0.6 m: d = -30.2 px at
        infinity).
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
    binocular_method: the matcher of binocular mode (two rectified views; monocular mode
        always runs the speckle matcher): 'sgbm' (default: semi-global matching, see
        :mod:`.binocular`; there ``block_size`` is SGBM's block, 5 recommended, and the
        speckle filter runs at full resolution with the whole window) or 'speckle' (this
        matcher with the right view as its reference).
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
    binocular_method: str = 'sgbm'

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
        if self.binocular_method not in BINOCULAR_METHODS:
            raise ConfigError(f'expected binocular_method in {BINOCULAR_METHODS}, got'
                              f' {self.binocular_method!r}')
        if not (isinstance(self.threads, int) and 1 <= self.threads <= 64):
            raise ConfigError(f'expected threads in [1, 64], got {self.threads}')

    @property
    def max_disparity(self) -> int:
        """Largest searched disparity (px)."""
        return self.min_disparity + self.num_disparities - 1
