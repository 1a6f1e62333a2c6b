"""What a data-set build is asked to do, recorded with every output it makes."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import stereofas_ros
from stereofas_ros.errors import ConfigError
from stereofas_ros.quality import (
    CROP_SCALE,
    CROP_SIZE,
    DARK_FRACTION,
    DETECT_WIDTH,
    MIN_FACE_PX,
)

# Frames between two face detections; the box of the last detection serves the ones between
# (a head moves little in 1/6 s, the detector costs ~4x the depth + D2C of a frame).
DETECT_EVERY = 5


@dataclass(frozen=True)
class BuildOptions:
    """crop_size: side of the face crops (px); crop_scale: crop side / the face box's longer
    side; detect_every: run the face detector on every N-th frame."""

    crop_size: int = CROP_SIZE
    crop_scale: float = CROP_SCALE
    detect_every: int = DETECT_EVERY

    def __post_init__(self) -> None:
        if not 8 <= self.crop_size <= 1024:
            raise ConfigError(f'expected a crop size in [8, 1024] px, got {self.crop_size}')
        if not 0.5 <= self.crop_scale <= 4.0:
            raise ConfigError(f'expected a crop scale in [0.5, 4], got {self.crop_scale}')
        if self.detect_every < 1:
            raise ConfigError(f'expected --detect-every >= 1, got {self.detect_every}')

    def to_dict(self) -> dict[str, Any]:
        """The options, the package version and the detector's settings: what the outputs
        depend on besides the sessions."""
        return {**asdict(self), 'package_version': stereofas_ros.__version__,
                'detector': {'model': 'lbpcascade_frontalface (scikit-image)',
                             'width': DETECT_WIDTH, 'min_face_px': MIN_FACE_PX},
                'ir_dark_fraction': DARK_FRACTION}
