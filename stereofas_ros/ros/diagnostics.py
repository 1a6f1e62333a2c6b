"""``/diagnostics`` for a node: a DiagnosticArray at 1 Hz, one status per stream or stage group.

The figures and the level rule are :mod:`stereofas_ros.pipeline` ``Health`` (pure); this
module owns the publisher and the message layout. A node (the separate ones, or the one-process
``acquisition``) uses it like this::

    from stereofas_ros.ros.diagnostics import DiagnosticsPublisher, diagnostics_params

    SPECS = [..., *diagnostics_params()]          # diagnostics.period_s, .latency_budget_ms
    self.diag = DiagnosticsPublisher.from_params(self, self.p)
    rgb = self.diag.stream('rgb/image_raw', expected_hz=lambda: self.p['fps'])
    rgb.tick(stamp_ns)               # per message published / received; latency = now - stamp
    out = self.diag.stream('depth/image_raw')     # no expected rate: its input's rate
    out.tick_input()                 # per input message
    with self.diag.stage('depth', stream='depth/image_raw'):
        ...                          # stage time, p50 / p95
    self.diag.set_queue('sync', lambda: max(sync.pending.values()), stream='depth/image_raw')
    self.diag.stream('aligned/depth/image_raw', dropped=lambda: max(sync.dropped.values()))
    self.diag.count_drop('rgb/image_raw', 1)      # or count drops here
    self.diag.remove('rgb/image_raw')             # a stream no longer there (not an ERROR)

``stream``, ``stage``, ``set_queue``, ``count_drop`` and ``remove`` are thread-safe and cheap
(a lock and a deque append). Each status is named ``<node name>: <group>`` (e.g.
``camera_driver: rgb/image_raw``), its hardware_id is the node's namespace (the camera), and its
key-values are, as text: ``rate_hz``, ``expected_hz``, ``input_hz`` (of an input), ``count``,
``dropped``, ``latency_p50_ms``, ``latency_p95_ms``, ``stage_<name>_p50_ms``,
``stage_<name>_p95_ms``, ``queue_<name>`` and ``cpu_percent`` (the process with its stage
processes, % of one core); an unknown figure is ''. Once the node survived an unexpected
error (``count_error``, from the runner), a status ``<node name>: errors`` carries
``errors``, ``errors_recent`` and ``last_error``. Levels: see ``stereofas_ros.pipeline.health``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from contextlib import AbstractContextManager
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from stereofas_ros.contract import DIAGNOSTICS_TOPIC
from stereofas_ros.pipeline import Health, HealthReport, HealthRule, StreamFigures, StreamHealth
from stereofas_ros.ros.conversions import ns_to_stamp
from stereofas_ros.ros.params import Param
from stereofas_ros.ros.probe import child_pids, cpu_seconds

ERRORS_STATUS = 'errors'  # the status of the unexpected errors a node survived
LATENCY_BUDGET_MS = 100.0  # the nodes' default: a frame older than this is late for a viewer


def diagnostics_params(latency_budget_ms: float = LATENCY_BUDGET_MS) -> list[Param]:
    """The node parameters of /diagnostics (read-only: set at start-up)."""
    return [
        Param('diagnostics.period_s', 1.0, '/diagnostics publication period (s)',
              read_only=True, range=(0.1, 60.0)),
        Param('diagnostics.latency_budget_ms', float(latency_budget_ms),
              'WARN when a stream latency p95 (capture stamp to publish / receive) or a stage'
              ' time p95 is over this (ms); 0: no latency check (e.g. a replay without'
              ' use_sim_time)', read_only=True, range=(0.0, 1e6)),
    ]


def _text(value: float | None, digits: int = 2) -> str:
    return '' if value is None else f'{value:.{digits}f}'


def status_from_figures(f: StreamFigures, node_name: str, hardware_id: str,
                        cpu_percent: float | None) -> DiagnosticStatus:
    """One DiagnosticStatus (see the module docstring for its keys)."""
    values = [('rate_hz', _text(f.rate_hz)), ('expected_hz', _text(f.expected)),
              ('input_hz', _text(f.input_hz))]
    lat = f.latency_ms
    values += [('count', str(f.count)), ('dropped', str(f.dropped)),
               ('latency_p50_ms', _text(lat[0] if lat else None)),
               ('latency_p95_ms', _text(lat[1] if lat else None))]
    for stage, (p50, p95) in f.stages.items():
        values += [(f'stage_{stage}_p50_ms', _text(p50)), (f'stage_{stage}_p95_ms', _text(p95))]
    values += [(f'queue_{q}', str(n)) for q, n in f.queues.items()]
    values.append(('cpu_percent', _text(cpu_percent, 1)))
    return DiagnosticStatus(level=bytes([int(f.level)]), name=f'{node_name}: {f.name}',
                            message=f.message, hardware_id=hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in values])


def array_from_report(report: HealthReport, node_name: str, hardware_id: str,
                      stamp_ns: int) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.status = [status_from_figures(f, node_name, hardware_id, report.cpu_percent)
                  for f in report.streams]
    e = report.errors
    if e.count:  # the unexpected errors the node survived (see ros.runner)
        msg.status.append(DiagnosticStatus(
            level=bytes([int(e.level)]), name=f'{node_name}: {ERRORS_STATUS}',
            message=f'{e.recent} in the last window; last: {e.last}' if e.recent else 'OK',
            hardware_id=hardware_id,
            values=[KeyValue(key='errors', value=str(e.count)),
                    KeyValue(key='errors_recent', value=str(e.recent)),
                    KeyValue(key='last_error', value=e.last)]))
    return msg


def process_tree_cpu_s() -> float:
    """CPU seconds of this process and of its live children (the acquisition's stage
    processes, ``pipeline.processes``)."""
    return time.process_time() + sum(cpu_seconds(c) for c in child_pids(os.getpid()))


class DiagnosticsPublisher:
    """Publishes the node's :class:`Health` on /diagnostics every ``period_s``; see the
    module docstring. ``hardware_id``: default the node's namespace."""

    def __init__(self, node: Node, period_s: float = 1.0,
                 latency_budget_ms: float = LATENCY_BUDGET_MS, *,
                 hardware_id: str | None = None, rule: HealthRule | None = None) -> None:
        self.node = node
        self.health = Health(rule or HealthRule(latency_budget_ms=float(latency_budget_ms)),
                             wall=lambda: node.get_clock().now().nanoseconds,
                             process_clock=process_tree_cpu_s)
        self.hardware_id = node.get_namespace() if hardware_id is None else hardware_id
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, QoSProfile(
            depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.timer = node.create_timer(float(period_s), self.publish)

    @classmethod
    def from_params(cls, node: Node, p: Mapping[str, Any], **kwargs: Any
                    ) -> DiagnosticsPublisher:
        """From the values of :func:`diagnostics_params` in ``p`` (a node's ``self.p``)."""
        return cls(node, float(p['diagnostics.period_s']),
                   float(p['diagnostics.latency_budget_ms']), **kwargs)

    def stream(self, name: str, expected_hz: float | Callable[[], float | None] | None = None,
               dropped: Callable[[], int] | None = None) -> StreamHealth:
        return self.health.stream(name, expected_hz, dropped)

    def stage(self, name: str, stream: str | None = None) -> AbstractContextManager[None]:
        return self.health.stage(name, stream)

    def set_queue(self, name: str, depth: int | Callable[[], int],
                  stream: str | None = None) -> None:
        self.health.set_queue(name, depth, stream)

    def count_drop(self, stream: str, n: int = 1) -> None:
        self.health.count_drop(stream, n)

    def remove(self, name: str) -> None:
        self.health.remove(name)

    def count_error(self, text: str) -> None:
        self.health.count_error(text)

    def relative(self, topic: str) -> str:
        """A topic's name relative to the node's namespace when it is inside it (a status
        name like ``rgb/image_raw``), else the name as given."""
        ns = self.node.get_namespace().rstrip('/') + '/'
        return topic[len(ns):] if topic.startswith(ns) and ns != '/' else topic

    def publish(self) -> DiagnosticArray:
        """Publish (and return) the statuses now; the timer calls this."""
        msg = array_from_report(self.health.report(), self.node.get_name(), self.hardware_id,
                                self.node.get_clock().now().nanoseconds)
        self.pub.publish(msg)
        return msg
