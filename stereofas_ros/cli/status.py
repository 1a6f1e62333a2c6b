"""``stereofas status``: the live /diagnostics table of the running nodes, in a terminal.

One row per DiagnosticStatus (every node sends one per stream at 1 Hz): name, level, message,
rate / expected rate, drops, latency p50 / p95 and the process CPU. A row not refreshed for
``STALE_S`` seconds (its node stopped) shows as STALE. ``--once`` prints one table a period
after the first message and exits 0; without messages within ``--timeout`` it exits 1. The
graph is found as every node finds it: ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE from
the environment, the shipped DDS profile unless one is chosen.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Iterable, Mapping
from typing import Any, TextIO

from stereofas_ros.contract import DIAGNOSTICS_TOPIC
from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline import LEVEL_NAMES, STALE_S
from stereofas_ros.ros.dds import apply_default_dds_profile

FIRST_PERIOD_S = 1.1  # --once: every 1 Hz node has published once this long after the first
CLEAR = '\x1b[H\x1b[2J'
COLUMNS = (('name', 44), ('level', 5), ('rate/exp Hz', 11), ('drops', 5),
           ('p50/p95 ms', 11), ('cpu %', 5), ('message', 0))


def add_parser(sub: Any) -> None:
    p = sub.add_parser('status', help='the live /diagnostics table (rate, drops, latency and'
                       ' level of every stream)', description=__doc__.split('\n\n')[1])
    p.add_argument('--once', action='store_true',
                   help='print one table after the first full period and exit')
    p.add_argument('--timeout', type=float, default=10.0,
                   help='exit 1 when no /diagnostics arrived within this many seconds'
                   ' (default 10)')
    p.set_defaults(func=run)


def level_name(level: Any) -> str:
    value = level[0] if isinstance(level, (bytes, bytearray)) else int(level)
    return LEVEL_NAMES.get(value, str(value))


def _pair(a: str, b: str) -> str:
    return f'{a or "-"}/{b or "-"}'


def row(status: Any, age_s: float) -> tuple[str, ...]:
    """The table cells of one DiagnosticStatus received ``age_s`` ago."""
    kv: Mapping[str, str] = {k.key: k.value for k in status.values}
    level = 'STALE' if age_s > STALE_S else level_name(status.level)
    return (status.name, level,
            _pair(_short(kv.get('rate_hz', '')), _short(kv.get('expected_hz', ''))),
            kv.get('dropped', '') or '-',
            _pair(_short(kv.get('latency_p50_ms', '')), _short(kv.get('latency_p95_ms', ''))),
            kv.get('cpu_percent', '') or '-', status.message)


def _short(value: str) -> str:
    """'29.97' -> '30.0'; '' stays ''."""
    try:
        return f'{float(value):.1f}'
    except ValueError:
        return value


def format_table(rows: Iterable[tuple[str, ...]]) -> str:
    lines = []
    for cells in [tuple(c for c, _ in COLUMNS), *rows]:
        lines.append('  '.join(cell.ljust(width) if width else cell
                               for cell, (_, width) in zip(cells, COLUMNS, strict=True))
                     .rstrip())
    return '\n'.join(lines)


class StatusTable:
    """The newest status of each name, with when it arrived (monotonic s)."""

    def __init__(self) -> None:
        self.latest: dict[str, tuple[Any, float]] = {}
        self.first: float | None = None

    def add(self, msg: Any, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if self.first is None:
            self.first = now
        for status in msg.status:
            self.latest[status.name] = (status, now)

    def render(self, now: float | None = None) -> str:
        now = time.monotonic() if now is None else now
        return format_table(row(s, now - t) for _, (s, t) in sorted(self.latest.items()))


def run(args: argparse.Namespace, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    if args.timeout <= 0:
        raise StereofasError(f'expected --timeout > 0, got {args.timeout}')
    apply_default_dds_profile()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    table = StatusTable()
    rclpy.init()
    node = rclpy.create_node('stereofas_status')
    # best effort takes every publisher's statuses (reliable ones match it too)
    node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, table.add, QoSProfile(
        depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
    start = time.monotonic()
    shown = 0.0
    live = not args.once
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
            now = time.monotonic()
            if table.first is None:
                if now - start > args.timeout:
                    print(f'stereofas status: no {DIAGNOSTICS_TOPIC} within'
                          f' {args.timeout:g} s (are the nodes running, with this'
                          ' ROS_DOMAIN_ID?)', file=sys.stderr)
                    return 1
                continue
            if not live:
                if now - table.first >= FIRST_PERIOD_S:
                    print(table.render(now), file=out)
                    return 0
            elif now - shown >= 1.0:
                shown = now
                clear = CLEAR if out.isatty() else ''
                print(f'{clear}{table.render(now)}\n', file=out, flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
