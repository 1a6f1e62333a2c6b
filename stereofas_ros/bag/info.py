"""``bag info`` as plain data: per-topic counts, first/last times and rates of a bag."""

from __future__ import annotations

import os
from typing import Any

from stereofas_ros.bag.mcapsummary import mcap_topic_times
from stereofas_ros.bag.reader import BagPlayback
from stereofas_ros.bag.sqlite import sqlite_topic_times
from stereofas_ros.errors import BagError


def _topic_times(bag: BagPlayback) -> dict[str, tuple[int, int | None, int | None]]:
    """topic -> (count, first, last): from the MCAP index / SQL, else a scan of the bag."""
    out: dict[str, tuple[int, int | None, int | None]] = {}
    try:
        for f in bag.layout.files:
            part = (mcap_topic_times(f) if bag.layout.storage == 'mcap'
                    else sqlite_topic_times(f))
            for t, (n, first, last) in part.items():
                n0, f0, l0 = out.get(t, (0, None, None))
                out[t] = (n0 + n,
                          first if f0 is None else (f0 if first is None else min(f0, first)),
                          last if l0 is None else (l0 if last is None else max(l0, last)))
        return out
    except BagError:
        out = {}
    for topic, ts, _ in bag.messages():
        n0, f0, l0 = out.get(topic, (0, None, None))
        out[topic] = (n0 + 1, ts if f0 is None else min(f0, ts),
                      ts if l0 is None else max(l0, ts))
    return out


def rate_hz(count: int, first_ns: int | None, last_ns: int | None) -> float | None:
    """Mean message rate from the first and last timestamps (None: fewer than 2 messages)."""
    if count < 2 or first_ns is None or last_ns is None or last_ns <= first_ns:
        return None
    return (count - 1) / ((last_ns - first_ns) / 1e9)


def bag_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What the bag itself holds, as plain data (``stereofas bag info`` adds the session).

    ``{'path', 'storage', 'files': [{'path', 'bytes'}], 'message_count', 'start_ns', 'end_ns',
    'duration_s', 'topics': {name: {'type', 'count', 'first_ns', 'last_ns', 'rate_hz',
    'latched', 'dropped'}}, 'custom_data'}``. ``dropped`` is None: the bag does not know its
    drops (the session.yaml beside it does). Raises :class:`BagError` naming the file for a
    bag that does not read.
    """
    with BagPlayback(path) as bag:
        times = _topic_times(bag)
        layout = bag.layout
        topics = {}
        for name, t in bag.topics.items():
            n, first, last = times.get(name, (t.count, None, None))
            topics[name] = {'type': t.msgtype, 'count': int(n), 'first_ns': first,
                            'last_ns': last, 'rate_hz': rate_hz(n, first, last),
                            'latched': t.latched, 'dropped': None}
        return {
            'path': str(layout.path),
            'storage': layout.storage,
            'files': [{'path': str(f), 'bytes': f.stat().st_size} for f in layout.files],
            'message_count': bag.message_count,
            'start_ns': bag.start_ns,
            'end_ns': bag.end_ns,
            'duration_s': ((bag.end_ns - bag.start_ns) / 1e9
                           if bag.start_ns is not None and bag.end_ns is not None else 0.0),
            'topics': topics,
            'custom_data': bag.custom_data,
        }
