"""Depth calibration of the projector: f b and z0 fitted to speckle images of a flat wall at
known distances, and the projector YAML (with its reference PNG) written."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from stereofas_ros.camera import Projector, save_projector
from stereofas_ros.depth.config import MatcherConfig
from stereofas_ros.depth.matcher import match_disparity
from stereofas_ros.depth.prefilter import PreparedImage, prepare_image
from stereofas_ros.depth.reference import save_reference_png
from stereofas_ros.errors import CalibrationError, ConfigError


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
