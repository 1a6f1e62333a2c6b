"""The /diagnostics rows the page shows: per status its level (OK / WARN / ERROR / STALE,
coloured by the page), rate against expected rate, drops, latency and message."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from stereofas_ros.pipeline import LEVEL_NAMES, STALE_S


def status_row(status: Mapping[str, Any], age_s: float) -> dict[str, Any]:
    """``status``: name, level (int), message, values (key -> text), as the bridge keeps
    each DiagnosticStatus."""
    kv = status['values']
    level = 'STALE' if age_s > STALE_S else LEVEL_NAMES.get(int(status['level']), 'ERROR')
    return {'name': status['name'], 'level': level, 'message': status['message'],
            'rate_hz': kv.get('rate_hz', ''), 'expected_hz': kv.get('expected_hz', ''),
            'dropped': kv.get('dropped', ''), 'latency_p50_ms': kv.get('latency_p50_ms', ''),
            'latency_p95_ms': kv.get('latency_p95_ms', ''),
            'cpu_percent': kv.get('cpu_percent', '')}


def status_rows(latest: Mapping[str, tuple[Mapping[str, Any], float]],
                now: float | None = None) -> list[dict[str, Any]]:
    """name -> (status, monotonic time received) as rows, sorted by name."""
    now = time.monotonic() if now is None else now
    return [status_row(s, now - t) for _, (s, t) in sorted(latest.items())]
