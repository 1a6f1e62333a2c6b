"""What every frame source behind the camera driver yields, and the protocol it follows.

A source yields :class:`Capture` objects: one RGB image, one 960 nm flood IR image and one
speckle (laser on) IR image that belong to the same instant. The sources: the embedded
synthetic camera (``synthetic.SyntheticSource``) and UVC devices (``opencv.OpenCVSource``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass
class Capture:
    """One capture. rgb: (H, W, 3) uint8 RGB order; ir, speckle: (h, w) uint8 or uint16."""

    rgb: np.ndarray
    ir: np.ndarray
    speckle: np.ndarray


class FrameSource(Protocol):
    def grab(self, index: int) -> Capture:
        """The capture with this running index; raises DeviceError when none comes."""

    def close(self) -> None: ...
