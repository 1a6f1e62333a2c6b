"""What the synthetic camera shows: the scene kind and the configuration of one camera."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from stereofas_ros.errors import ConfigError
from stereofas_ros.sources.materials import Material


class SceneKind(enum.Enum):
    """face: a presentation in front of a tilted wall; plane: a wall only; board: a
    calibration board at varying poses."""

    FACE = 'face'
    PLANE = 'plane'
    BOARD = 'board'


@dataclass(frozen=True)
class SyntheticConfig:
    """What the synthetic camera shows. Distances in metres.

    distance_m: depth of the face (the head ellipsoid's apex, between the cheeks) or of the
    sheet / wall. background_m: depth of the background plane (0: distance + 0.6 m).
    pattern: 'astra' (a real Orbbec IR dot pattern, shipped), 'random' (generated dots) or a
    path to a PNG. motion: slight head motion over time. time_offset_s: the capture instant
    (and head-motion time) of frame 0: frame ``i`` is at ``time_offset_s + i / fps``, so a
    driver that changes fps keeps the motion continuous by moving the offset.
    """

    material: Material = Material.LIVE
    scene: SceneKind = SceneKind.FACE
    distance_m: float = 0.5
    background_m: float = 0.0
    seed: int = 0
    fps: float = 30.0
    motion: bool = True
    pattern: str = 'astra'
    noise_dn: float = 1.0
    ir_gain: float = 200.0
    ambient_dn: float = 6.0
    time_offset_s: float = 0.0
    # scene='board': a calibration board at varying poses (a new pose every frame, cycling
    # through board_poses of them), rendered through both cameras with their distortion.
    board: str = 'circles'
    board_cols: int = 7
    board_rows: int = 6
    board_spacing_m: float = 0.03
    board_ring: bool = True
    board_poses: int = 40

    def validate(self) -> None:
        if not (0.15 <= self.distance_m <= 5.0):
            raise ConfigError(f'expected distance_m in [0.15, 5.0], got {self.distance_m}')
        if self.background_m and self.background_m <= self.distance_m + 0.1:
            raise ConfigError(
                f'expected background_m > distance_m + 0.1 m, got {self.background_m}'
            )
        if not (0.0 < self.fps <= 1000.0):
            raise ConfigError(f'expected fps in (0, 1000], got {self.fps}')
        if not (0.0 <= self.noise_dn <= 50.0):
            raise ConfigError(f'expected noise_dn in [0, 50], got {self.noise_dn}')
        if not math.isfinite(self.time_offset_s):
            raise ConfigError(f'expected a finite time_offset_s, got {self.time_offset_s}')
        if self.board_poses < 3:
            raise ConfigError(f'expected board_poses >= 3, got {self.board_poses}')

    def time_s(self, index: int) -> float:
        """The capture instant of frame ``index`` (s): ``time_offset_s + index / fps``."""
        return self.time_offset_s + index / self.fps
