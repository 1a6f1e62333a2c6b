"""What every frame source behind the camera driver yields, and the protocol it follows.

A source yields :class:`Capture` objects: one RGB image, one 960 nm flood IR image and one
speckle (laser on) IR image that belong to the same instant. The sources: the embedded
synthetic camera (``synthetic.SyntheticSource``), UVC devices and files
(``opencv.OpenCVSource``) and Orbbec modules or their recordings (``orbbec.OrbbecSource``).
A source that knows more says so: the capture's device time and the device's own depth, and
``calibration()`` (the factory calibration) where the device stores one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from stereofas_ros.camera import CameraModel, Extrinsics


@dataclass
class Capture:
    """One capture. rgb: (H, W, 3) uint8 RGB order; ir, speckle: (h, w) uint8 or uint16
    (10-bit values). depth_mm: the device's depth in the IR frame ((h, w) uint16 mm, 0 =
    invalid), where it computes one; device_time_ns: the device's timestamp of the capture
    (its own clock: map it with ``DeviceClock``), None where it has none."""

    rgb: np.ndarray
    ir: np.ndarray
    speckle: np.ndarray
    depth_mm: np.ndarray | None = None
    device_time_ns: int | None = None


@dataclass(frozen=True)
class DeviceCalibration:
    """A device's factory calibration; ``notes`` say what did not fit the models (dropped
    coefficients) or is missing (T_rgb_from_ir None), one line each."""

    rgb: CameraModel
    ir: CameraModel
    T_rgb_from_ir: Extrinsics | None
    notes: tuple[str, ...] = ()


class FrameSource(Protocol):
    def grab(self, index: int) -> Capture:
        """The capture with this running index; raises DeviceError when none comes."""

    def close(self) -> None: ...
