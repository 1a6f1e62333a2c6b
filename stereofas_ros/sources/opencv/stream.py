"""One OpenCV stream: opened by kind (device, video file, image sequence), its frames as the
project's images with a capture time, and a device that vanishes reopened.

Capture times: a video file's own (CAP_PROP_POS_MSEC), an image sequence's index / fps, a
device's buffer time where the backend gives one (V4L2: the driver's timestamp) else the
host's monotonic time when the frame was read.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from stereofas_ros.errors import DeviceError
from stereofas_ros.sources.opencv.config import Kind, StreamConfig
from stereofas_ros.sources.pixels import to_ir_bits, yuyv_grey

Opener = Callable[[StreamConfig], Any]  # -> an opened cv2.VideoCapture (or a stand-in)


def open_capture(cfg: StreamConfig) -> Any:
    """cv2.VideoCapture for ``cfg``: IR streams with CAP_PROP_CONVERT_RGB off, devices with
    the fourcc, size and rate asked for."""
    raw = [cv2.CAP_PROP_CONVERT_RGB, 0] if cfg.ir else []
    if cfg.kind is Kind.SEQUENCE:
        return cv2.VideoCapture(cfg.spec, cv2.CAP_IMAGES)  # read unchanged: 16-bit stays
    if cfg.kind is Kind.VIDEO:
        return cv2.VideoCapture(cfg.spec, cv2.CAP_FFMPEG, raw)
    cap = cv2.VideoCapture(int(cfg.spec) if cfg.spec.isdigit() else cfg.spec, cv2.CAP_V4L2)
    if cfg.fourcc:
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*cfg.fourcc))
    cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
    cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
    cap.set(cv2.CAP_PROP_FPS, cfg.fps)
    if cfg.ir:
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)
    return cap


class Stream:
    """See the module docstring. ``log`` hears of a device lost and reopened, once each."""

    def __init__(self, cfg: StreamConfig, opener: Opener = open_capture,
                 log: Callable[[str], object] | None = None,
                 clock: Callable[[], float] = time.monotonic, reopen_s: float = 1.0) -> None:
        cfg.validate()
        self.cfg, self._opener, self._log, self._clock = cfg, opener, log, clock
        self.reopen_s = reopen_s
        self.index = 0
        self.ended = False
        self.lost_at: float | None = None
        self.cap = opener(cfg)
        if not self.cap.isOpened():
            self.cap.release()
            raise DeviceError(f'expected an openable {cfg.kind.value} {cfg.spec!r} for'
                              f' {cfg.name}, got none')

    def _say(self, msg: str) -> None:
        if self._log is not None:
            self._log(msg)

    def _lost(self) -> DeviceError:
        return DeviceError(f'{self.cfg.name} device {self.cfg.spec} lost: reopening every'
                           f' {self.reopen_s:g} s')

    def _reopen(self) -> None:
        assert self.lost_at is not None
        if self._clock() - self.lost_at < self.reopen_s:
            raise self._lost()
        cap = self._opener(self.cfg)
        if not cap.isOpened():
            cap.release()
            self.lost_at = self._clock()
            raise self._lost()
        self.cap, self.lost_at = cap, None
        self._say(f'{self.cfg.name} device {self.cfg.spec} reopened')

    def read(self) -> tuple[int, np.ndarray]:
        """(capture time ns, image); DeviceError at the end of a file or while a device is
        lost."""
        cfg = self.cfg
        if self.ended:
            raise DeviceError(f'expected more frames, got the end of {cfg.spec}')
        if self.lost_at is not None:
            self._reopen()
        ok, frame = self.cap.read()
        if not ok or frame is None:
            if cfg.kind is not Kind.DEVICE:
                self.ended = True
                raise DeviceError(f'expected more frames, got the end of {cfg.spec}')
            self.cap.release()
            self.lost_at = self._clock()
            err = self._lost()
            self._say(str(err))
            raise err
        if cfg.kind is Kind.SEQUENCE:
            t_ns = round(self.index * 1e9 / cfg.fps)
        else:
            msec = float(self.cap.get(cv2.CAP_PROP_POS_MSEC))
            t_ns = (round(msec * 1e6) if msec > 0 or cfg.kind is Kind.VIDEO
                    else round(self._clock() * 1e9))
        self.index += 1
        return t_ns, self._image(frame)

    def _image(self, frame: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        img = ir_frame(frame, cfg) if cfg.ir else colour_frame(frame)
        if img.shape[:2] != (cfg.height, cfg.width):
            raise DeviceError(f'expected {cfg.name} frames of {cfg.width}x{cfg.height}, got'
                              f' {img.shape[1]}x{img.shape[0]}')
        return img

    def release(self) -> None:
        self.cap.release()


def colour_frame(frame: np.ndarray) -> np.ndarray:
    """OpenCV's BGR (or grey, BGRA) frame as (H, W, 3) RGB."""
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
    code = cv2.COLOR_BGRA2RGB if frame.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(frame, code)


def ir_frame(frame: np.ndarray, cfg: StreamConfig) -> np.ndarray:
    """An IR buffer read with CONVERT_RGB off, by ``cfg.ir_format``: Y8 (uint8), Y16 (uint16
    with ``ir_bits`` bits, to 10), YUYV (its grey plane); a backend that returns a raw
    one-row buffer is reshaped to the stream size."""
    fmt, w, h = cfg.ir_format, cfg.width, cfg.height
    if fmt == 'YUYV' or (fmt == 'auto' and frame.ndim == 3 and frame.shape[2] == 2):
        return yuyv_grey(frame, w, h)
    if frame.dtype == np.uint8 and frame.size == w * h * 2 and fmt in ('Y16', 'auto') \
            and frame.shape[:2] != (h, w):
        frame = np.ascontiguousarray(frame).reshape(-1).view('<u2').reshape(h, w)
    if frame.ndim == 3:
        frame = frame[..., 0] if frame.shape[2] in (1, 3, 4) else frame
    if frame.dtype == np.uint16 or fmt == 'Y16':
        return to_ir_bits(frame.astype(np.uint16), cfg.ir_bits)
    return np.ascontiguousarray(frame)
