"""What a calibration gives: the mono and stereo results and both together."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from stereofas_ros.calibration.lens_model import ModelChoice
from stereofas_ros.calibration.quality import QualityGates
from stereofas_ros.camera import CameraModel, Extrinsics


@dataclass(frozen=True, eq=False)
class MonoResult:
    """A mono calibration.

    per_view_errors: one RMS reprojection error (px) per *input* view, with the final model
    (rejected views through their own solvePnP pose); NaN where the board was not found.
    kept / rejected / not_found: input view indices. poses: T_cam_from_board of kept views.
    points: image points (N, 2) of the kept and rejected views, for the report.
    coverage_cells: (rows, cols) int counts of kept points per cell of the coverage grid.
    std_intrinsics: standard deviations of (fx, fy, cx, cy) in px (OpenCV's estimate; it
    stays small for degenerate, fronto-parallel data). max_tilt_deg: the largest angle
    between a kept view's board normal and the optical axis; normal_spread_deg: the largest
    angle between two kept views' normals. model: the distortion model used and why.
    std: the standard deviation of each estimated parameter (fx, fy, cx, cy px, the
    distortion terms). warnings: parameters whose std is above
    ``lens_model.UNCERTAIN_FRACTION`` of their value. skipped: label -> reason of each
    image without a board (not used); labels: a name per input view (file names).
    """

    camera: CameraModel
    rms: float
    per_view_errors: tuple[float, ...]
    kept: tuple[int, ...]
    rejected: tuple[int, ...]
    not_found: tuple[int, ...]
    coverage: float
    coverage_cells: np.ndarray
    poses: Mapping[int, Extrinsics]
    points: Mapping[int, np.ndarray]
    std_intrinsics: tuple[float, float, float, float]
    max_tilt_deg: float
    normal_spread_deg: float
    passed_gates: bool
    reasons: tuple[str, ...]
    model: ModelChoice
    std: Mapping[str, float]
    warnings: tuple[str, ...]
    skipped: Mapping[str, str]
    labels: tuple[str, ...]

    @property
    def name(self) -> str:
        return self.camera.name

    @property
    def views(self) -> int:
        return len(self.kept)


@dataclass(frozen=True, eq=False)
class StereoResult:
    """Extrinsics between two cameras: ``T_second_from_first`` (X_second = R X_first + t, m).

    rms: the joint reprojection error (px) over both cameras. pairs: the input pair indices
    used; per_pair_errors: their RMS (px, the worse camera); rejected: outlier pairs.
    first / second: the camera models used (refined ones if ``refined``).
    """

    T_second_from_first: Extrinsics
    rms: float
    pairs: tuple[int, ...]
    per_pair_errors: tuple[float, ...]
    rejected: tuple[int, ...]
    first: CameraModel
    second: CameraModel
    refined: bool
    passed_gates: bool
    reasons: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class CalibrationResults:
    """Mono results by camera name (in order: first, second) and the stereo result."""

    mono: Mapping[str, MonoResult]
    stereo: StereoResult | None = None
    gates: QualityGates = field(default_factory=QualityGates)

    @property
    def reasons(self) -> tuple[str, ...]:
        out = [f'{name}: {r}' for name, m in self.mono.items() for r in m.reasons]
        if self.stereo is not None:
            out += [f'stereo: {r}' for r in self.stereo.reasons]
        return tuple(out)

    @property
    def passed_gates(self) -> bool:
        return not self.reasons

    @property
    def cameras(self) -> dict[str, CameraModel]:
        """The models to write: the stereo-refined ones if the stereo step refined them."""
        cams = {name: m.camera for name, m in self.mono.items()}
        if self.stereo is not None and self.stereo.refined:
            cams[self.stereo.first.name] = self.stereo.first
            cams[self.stereo.second.name] = self.stereo.second
        return cams
