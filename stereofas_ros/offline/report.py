"""What an offline run did: frames, problems, notes, outputs, timing."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from stereofas_ros.offline.frame_processor import FrameResult


@dataclass
class Report:
    """What an offline run did. duration_s: the session's length (frames x frame period);
    wall_s: the time it took."""

    frames: int = 0
    depth_frames: int = 0
    aligned_frames: int = 0
    problems: list[str] = field(default_factory=list)
    problem_frames: int = 0
    notes: list[str] = field(default_factory=list)
    calibration: str = ''
    params: str = ''  # where the stage parameters came from
    duration_s: float = 0.0
    wall_s: float = 0.0
    outputs: list[Path] = field(default_factory=list)
    first_stamp: int | None = None
    last_stamp: int | None = None

    def add(self, res: FrameResult) -> None:
        self.frames += 1
        self.depth_frames += bool(res.depth_source)
        self.aligned_frames += bool(res.aligned_source)
        if res.problems:
            self.problem_frames += 1
            if len(self.problems) < 5:
                self.problems += [f'frame {res.index} (stamp {res.stamp_ns}): {p}'
                                  for p in res.problems]
        if self.first_stamp is None:
            self.first_stamp = res.stamp_ns
        self.last_stamp = res.stamp_ns if self.last_stamp is None else max(self.last_stamp,
                                                                           res.stamp_ns)

    def finish(self, t0: float) -> None:
        self.wall_s = time.perf_counter() - t0
        if self.frames > 1 and self.first_stamp is not None and self.last_stamp is not None:
            span = (self.last_stamp - self.first_stamp) / 1e9
            self.duration_s = span * self.frames / (self.frames - 1)

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else 0.0


Progress = Callable[[int, int], None]
