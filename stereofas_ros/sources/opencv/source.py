"""UVC / V4L2 devices, video files and image sequences as a frame source, through OpenCV:
one colour stream, one IR stream, paired by capture time.

Structured-light modules that expose their IR sensor over UVC stream it with the laser on,
so the IR stream's frame is published as the speckle image and, lacking a separate flood
frame, as the IR image too.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from stereofas_ros.errors import DeviceError
from stereofas_ros.sources.base import Capture
from stereofas_ros.sources.opencv.config import Kind, StreamConfig
from stereofas_ros.sources.opencv.pairing import Pairer
from stereofas_ros.sources.opencv.stream import Opener, Stream, open_capture


class OpenCVSource:
    """``rgb`` and ``ir`` streams, paired when their capture times are within
    ``tolerance_s`` (0: half a frame period at the slower rate); frames left without a
    partner are counted in ``dropped``. A device's capture time goes with the capture
    (``device_time_ns``); a file's does not (it is not a clock)."""

    def __init__(self, rgb: StreamConfig, ir: StreamConfig, tolerance_s: float = 0.0,
                 log: Callable[[str], object] | None = None, opener: Opener = open_capture,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.streams: list[Stream] = []
        try:
            for cfg in (rgb, ir):
                self.streams.append(Stream(cfg, opener, log, clock))
        except DeviceError:
            self.close()
            raise
        self.tolerance_s = tolerance_s or 0.5 / min(rgb.fps, ir.fps)
        self.pairer = Pairer(self.streams[0].read, self.streams[1].read,
                             round(self.tolerance_s * 1e9))
        self._device = ir.kind is Kind.DEVICE

    @property
    def dropped(self) -> dict[str, int]:
        return {'rgb': self.pairer.dropped[0], 'ir': self.pairer.dropped[1]}

    def grab(self, index: int) -> Capture:
        pair = self.pairer.next_pair()
        if pair is None:
            raise DeviceError(
                f'expected rgb and ir frames within {self.tolerance_s * 1e3:g} ms of each'
                f' other, got none in {self.pairer.max_drops} frames (dropped so far:'
                f' {self.dropped})')
        (_, rgb), (t_ir, ir) = pair
        return Capture(rgb=rgb, ir=ir, speckle=ir,
                       device_time_ns=t_ir if self._device else None)

    def close(self) -> None:
        for s in self.streams:
            s.release()
        self.streams = []
