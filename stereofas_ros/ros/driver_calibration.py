"""The camera driver's calibration as another node sees and changes it: the camera_info it
publishes (the calibration in force) and its ``<stream>/set_camera_info`` services, through
which :meth:`DriverCalibration.push` applies a new calibration of every stream all or
nothing.

All or nothing: every calibration is first checked as the driver checks it (the CameraInfo
parsed and validated: K, D, size against the stream's); if the driver then refuses one, those
already applied are pushed back to the calibration that was in force (the driver keeps the
file it replaces as ``.bak``), and the reply says what was applied, refused and restored.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from rclpy.node import Node
from sensor_msgs.msg import CameraInfo
from sensor_msgs.srv import SetCameraInfo

from stereofas_ros.camera import CameraModel
from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.conversions import camera_info_from_model, model_from_camera_info
from stereofas_ros.ros.waiter import Waiter


def driver_would_refuse(stream: str, info: CameraInfo, current: CameraInfo) -> str:
    """Why the driver would refuse ``info`` for ``stream`` ('' if it would take it): its own
    checks (camera_driver's set_camera_info: the CameraInfo parsed and validated by
    ``model_from_camera_info``, K, D and size; the size must be the stream's, that of the
    ``current`` camera_info it publishes)."""
    try:
        model = model_from_camera_info(info, name=stream)
    except StereofasError as exc:
        return str(exc)
    w, h = int(current.width), int(current.height)
    if (model.width, model.height) != (w, h):
        return (f'expected an {stream.upper()} calibration for {w}x{h}, got'
                f' {model.width}x{model.height}')
    return ''


class DriverCalibration:
    """The driver's ``streams`` (in the order they are pushed) for ``node``: :meth:`note`
    each camera_info the driver publishes; ``timeout_s()`` bounds each wait for an answer."""

    def __init__(self, node: Node, streams: Sequence[str], callback_group: Any,
                 timeout_s: Callable[[], float]) -> None:
        self.node = node
        self.streams = tuple(streams)
        self.timeout_s = timeout_s
        self.clients: dict[str, Any] = {
            s: node.create_client(SetCameraInfo, f'{s}/set_camera_info',
                                  callback_group=callback_group) for s in self.streams}
        self._lock = threading.Lock()
        self._in_force: dict[str, CameraInfo] = {}

    def note(self, stream: str, info: CameraInfo) -> None:
        """The driver published ``info`` for ``stream``: its calibration in force."""
        with self._lock:
            self._in_force[stream] = info

    @property
    def in_force(self) -> dict[str, CameraInfo]:
        with self._lock:
            return dict(self._in_force)

    def push(self, cams: Mapping[str, CameraModel], nothing: str
             ) -> tuple[str, dict[str, CameraInfo]]:
        """Push the calibration of every stream, all or nothing; ``nothing``: what the reply
        says was left untouched besides the driver (e.g. the output folder).

        Returns ('', the driver's previous camera_info per stream) when every one was
        applied; otherwise the reply's message (what was applied, refused and restored) and
        {}.
        """
        nothing_at_all = f'nothing was pushed to the driver or written to {nothing}'
        for s in self.streams:
            if not self.clients[s].service_is_ready():
                return f'{self.clients[s].srv_name} is not available; {nothing_at_all}', {}
        previous = self.in_force
        missing = [f'{s}/camera_info' for s in self.streams if s not in previous]
        if missing:
            return (f'no {" or ".join(missing)} from the driver yet (needed to restore its'
                    f' calibration if it refuses the other one); {nothing_at_all}'), {}
        infos = {s: camera_info_from_model(cams[s]) for s in self.streams}
        for s in self.streams:
            why = driver_would_refuse(s, infos[s], previous[s])
            if why:
                return (f'the driver would refuse the {s} calibration: {why};'
                        f' {nothing_at_all}'), {}
        applied: list[str] = []
        for s in self.streams:
            ok, why, answered = self._push(s, infos[s])
            if not ok:
                # unanswered: it may have been applied all the same
                undo = applied + ([] if answered else [s])
                return (f'driver refused the {s} calibration: {why}'
                        + self.restore(undo, previous, unsure=() if answered else (s,))
                        + f'; nothing was written to {nothing}'), {}
            applied.append(s)
        return '', {s: previous[s] for s in self.streams}

    def restore(self, streams: Sequence[str], previous: Mapping[str, CameraInfo],
                unsure: tuple[str, ...] = ()) -> str:
        """Push the ``previous`` calibrations of ``streams`` back (last applied first; those
        in ``unsure`` may not have been applied); what happened, for the reply ('' for no
        streams)."""
        out = []
        for s in reversed(streams):
            ok, why, _ = self._push(s, previous[s])
            if ok:
                how = 'may have been' if s in unsure else 'had been'
                out.append(f'the new {s} calibration {how} applied and was restored to the'
                           ' previous one (the driver keeps the replaced file as .bak)')
            else:
                out.append(f'the new {s} calibration may be in force: restoring the previous'
                           f' one failed: {why}')
                self.node.get_logger().error(f'{s} calibration not restored: {why}')
        return ''.join(f'; {o}' for o in out)

    def _push(self, stream: str, info: CameraInfo) -> tuple[bool, str, bool]:
        """Send ``info`` to the driver's ``<stream>/set_camera_info``: (success, the driver's
        message or why not, whether the driver answered)."""
        client = self.clients[stream]
        if not client.service_is_ready():
            return False, f'{client.srv_name} is not available', True
        waiter = Waiter()
        client.call_async(SetCameraInfo.Request(camera_info=info)).add_done_callback(
            lambda f: waiter.set(f.result()))
        timeout = float(self.timeout_s())
        answer = waiter.wait(timeout)
        if answer is None:
            return False, f'no answer from {client.srv_name} within {timeout:g} s', False
        return bool(answer.success), str(answer.status_message), True
