"""UVC / V4L2 devices as a frame source, through OpenCV's VideoCapture."""

from __future__ import annotations

import cv2

from stereofas_ros.errors import DeviceError
from stereofas_ros.sources.base import Capture


class OpenCVSource:
    """Two UVC / V4L2 devices through cv2.VideoCapture: one colour, one IR.

    Structured-light modules that expose their IR sensor over UVC stream it with the laser
    on, so the IR device's frame is published as the speckle image and, lacking a separate
    flood frame, as the IR image too.
    """

    def __init__(self, rgb_device: str, ir_device: str, rgb_size: tuple[int, int],
                 ir_size: tuple[int, int], fps: float) -> None:
        self._caps: list[cv2.VideoCapture] = []
        for dev, (w, h) in ((rgb_device, rgb_size), (ir_device, ir_size)):
            cap = cv2.VideoCapture(int(dev) if dev.isdigit() else dev)
            if not cap.isOpened():
                self.close()
                raise DeviceError(f'expected an openable video device, got {dev!r}')
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
            cap.set(cv2.CAP_PROP_FPS, fps)
            self._caps.append(cap)
        self._sizes = (rgb_size, ir_size)

    def grab(self, index: int) -> Capture:
        # grab() both first, then retrieve(): the two exposures are as close as UVC allows.
        if not all(c.grab() for c in self._caps):
            raise DeviceError('expected a frame from both devices, got none (device lost?)')
        ok1, bgr = self._caps[0].retrieve()
        ok2, ir = self._caps[1].retrieve()
        if not (ok1 and ok2):
            raise DeviceError('expected decodable frames from both devices')
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr.ndim == 3 else cv2.cvtColor(
            bgr, cv2.COLOR_GRAY2RGB)
        if ir.ndim == 3:
            ir = cv2.cvtColor(ir, cv2.COLOR_BGR2GRAY)
        for img, (w, h), what in ((rgb, self._sizes[0], 'rgb'), (ir, self._sizes[1], 'ir')):
            if img.shape[1] != w or img.shape[0] != h:
                raise DeviceError(
                    f'expected {what} frames of {w}x{h}, got {img.shape[1]}x{img.shape[0]}'
                )
        return Capture(rgb=rgb, ir=ir, speckle=ir)

    def close(self) -> None:
        for c in self._caps:
            c.release()
        self._caps = []
