"""The console's side of the ROS graph: what any user could call or subscribe to.

The newest serialized image of each view topic (best effort, depth 1, raw: the callback only
keeps the bytes, the web side decodes at its view rate), the newest /diagnostics status of
every stream, and the recorder: found as the node that offers ``recorder/start`` in the
camera namespace (the one-process acquisition or session_recorder); a session starts by
setting the recorder's metadata parameters (``rcl_interfaces`` SetParameters: the recorder
checks them again) and calling ``recorder/start``; ``recorder/stop`` ends it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from stereofas_ros.console import VIEW_TOPICS
from stereofas_ros.contract import DIAGNOSTICS_TOPIC
from stereofas_ros.ros.recording import METADATA
from stereofas_ros.session import SessionMetadata

CALL_TIMEOUT_S = 15.0
RECORDER_CACHE_S = 1.0  # how long the found recorder is trusted before looking again


class ConsoleBridge(Node):
    """See the module docstring. ``namespace``: the camera's (default ``/camera``)."""

    def __init__(self, namespace: str = '/camera', **kwargs: Any) -> None:
        super().__init__('stereofas_console', **kwargs)
        self.camera_ns = '/' + namespace.strip('/')
        self._images: dict[str, tuple[int, bytes]] = {}
        self._statuses: dict[str, tuple[dict[str, Any], float]] = {}
        self._recorder: tuple[float, str | None] = (0.0, None)
        self._output_dir: dict[str, str] = {}
        self._asked: set[str] = set()  # get_parameters sent, no answer yet
        self._console_clients: dict[tuple[Any, str], Any] = {}
        self._lock = threading.Lock()
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        for topic in VIEW_TOPICS:
            self.create_subscription(Image, f'{self.camera_ns}/{topic}',
                                     partial(self._on_image, topic), qos, raw=True)
        self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics,
                                 QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT))

    # -- subscriptions (the executor's thread) -------------------------------------------

    def _on_image(self, topic: str, data: bytes) -> None:
        seq = self._images.get(topic, (0, b''))[0] + 1
        self._images[topic] = (seq, data)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for s in msg.status:
            level = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
            self._statuses[s.name] = ({'name': s.name, 'level': level, 'message': s.message,
                                       'values': {kv.key: kv.value for kv in s.values}}, now)

    def latest_images(self) -> Mapping[str, tuple[int, bytes]]:
        return dict(self._images)

    def latest_statuses(self) -> Mapping[str, tuple[Mapping[str, Any], float]]:
        return dict(self._statuses)

    # -- the recorder --------------------------------------------------------------------

    def recorder(self, fresh: bool = False) -> str | None:
        """The recorder node's full name (looked up again after RECORDER_CACHE_S s, or now
        when ``fresh``)."""
        at, name = self._recorder
        if not fresh and time.monotonic() - at < RECORDER_CACHE_S:
            return name
        wanted = f'{self.camera_ns}/recorder/start'
        found = None
        for node, ns in self.get_node_names_and_namespaces():
            try:
                services = self.get_service_names_and_types_by_node(node, ns)
            except Exception:  # noqa: BLE001 - the node left between the two calls
                continue
            if any(s == wanted for s, _ in services):
                found = f'{ns.rstrip("/")}/{node}'
                break
        self._recorder = (time.monotonic(), found)
        return found

    def _client(self, srv_type: Any, name: str) -> Any:
        with self._lock:
            key = (srv_type, name)
            if key not in self._console_clients:
                self._console_clients[key] = self.create_client(srv_type, name)
            return self._console_clients[key]

    def _call(self, srv_type: Any, name: str, request: Any = None) -> Any:
        """Call a service from a worker thread (the executor runs in another one)."""
        client = self._client(srv_type, name)
        if not client.wait_for_service(timeout_sec=CALL_TIMEOUT_S):
            raise TimeoutError(f'expected service {name} within {CALL_TIMEOUT_S:g} s')
        done = threading.Event()
        future = client.call_async(request if request is not None else srv_type.Request())
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(CALL_TIMEOUT_S):
            future.cancel()
            raise TimeoutError(f'expected an answer from {name} within {CALL_TIMEOUT_S:g} s')
        return future.result()

    def output_dir(self) -> str | None:
        """The recorder's output_dir (absolute; relative to this process's folder if the
        recorder gave a relative one), None until its get_parameters has answered: never
        blocks (the web side asks from its event loop), the first call sends the request."""
        node = self.recorder()
        if node is None:
            return None
        if node not in self._output_dir and node not in self._asked:
            self._asked.add(node)
            client = self._client(GetParameters, f'{node}/get_parameters')
            if not client.service_is_ready():
                self._asked.discard(node)  # ask again at the next call
                return None
            future = client.call_async(GetParameters.Request(names=['output_dir']))
            future.add_done_callback(partial(self._on_output_dir, node))
        return self._output_dir.get(node)

    def _on_output_dir(self, node: str, future: Any) -> None:
        self._asked.discard(node)
        resp = future.result()
        if resp is not None and resp.values and resp.values[0].string_value:
            self._output_dir[node] = str(Path(resp.values[0].string_value).resolve())

    def start_session(self, metadata: SessionMetadata) -> tuple[bool, str]:
        node = self.recorder()
        if node is None:
            return False, f'no recorder found (no node offers {self.camera_ns}/recorder/start)'
        values = metadata.to_dict()
        request = SetParameters.Request(parameters=[
            Parameter(n, value=values[n]).to_parameter_msg() for n in METADATA])
        try:
            resp = self._call(SetParameters, f'{node}/set_parameters', request)
            refused = [f'{n}: {r.reason}' for n, r in zip(METADATA, resp.results, strict=True)
                       if not r.successful]
            if refused:
                return False, 'the recorder refused ' + '; '.join(refused)
            ok, msg = self._trigger('start')
        except TimeoutError as exc:
            return False, str(exc)
        return ok, msg

    def _trigger(self, which: str) -> tuple[bool, str]:
        resp = self._call(Trigger, f'{self.camera_ns}/recorder/{which}')
        return bool(resp.success), str(resp.message)

    def stop_session(self) -> tuple[bool, str]:
        try:
            return self._trigger('stop')
        except TimeoutError as exc:
            return False, str(exc)
