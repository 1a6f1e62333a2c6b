"""Test helpers for /diagnostics: a collector node and a source that stops delivering."""

from __future__ import annotations

import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from stereofas_ros.errors import DeviceError

LEVEL_OK, LEVEL_WARN, LEVEL_ERROR = 0, 1, 2


class DiagCollector(Node):
    """Keeps the newest DiagnosticStatus of each name, and every array."""

    def __init__(self, context) -> None:
        super().__init__('diag_collector', context=context)
        self.lock = threading.Lock()
        self.latest: dict[str, DiagnosticStatus] = {}
        self.arrays: list[DiagnosticArray] = []
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on, QoSProfile(
            depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def _on(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.arrays.append(msg)
            for s in msg.status:
                self.latest[s.name] = s

    def status(self, name: str) -> DiagnosticStatus | None:
        with self.lock:
            return self.latest.get(name)

    def values(self, name: str) -> dict[str, str]:
        s = self.status(name)
        return {} if s is None else {kv.key: kv.value for kv in s.values}

    def level(self, name: str) -> int | None:
        s = self.status(name)
        return None if s is None else s.level[0]

    def levels_are(self, names, level: int) -> bool:
        return all(self.level(n) == level for n in names)

    def clear(self) -> None:
        with self.lock:
            self.latest.clear()
            self.arrays.clear()


class FailingSource:
    """A source whose device has gone: every grab raises (the driver logs and counts it)."""

    def grab(self, index: int):
        raise DeviceError(f'expected frame {index}, got none (device unplugged)')

    def close(self) -> None:
        pass
