"""A session recorded by the node that publishes its messages (the one-process acquisition):
the bytes it publishes, as they are, written by the bag's own thread, so that a pipeline
stage never waits for the file; its gaps (a source that stalled, a stage that stopped) are
outages in session.yaml, as session_recorder keeps them."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

from stereofas_ros.bag import OUTAGE_PERIODS, BagWriter, Outage, OutageTracker, QueuedBagWriter
from stereofas_ros.bag import make_qos as bag_qos
from stereofas_ros.contract import EXTRINSICS_TOPIC
from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.recording import NO_OUTAGE, session_summary, stop_section
from stereofas_ros.session import SessionWriter


def output_group(topic: str) -> str:
    """Which stage's output a topic is: 'raw', 'depth' or 'aligned' (the latched extrinsics
    are none of them: '')."""
    if topic.endswith(EXTRINSICS_TOPIC):
        return ''
    return 'aligned' if '/aligned/' in topic else 'depth' if '/depth/' in topic else 'raw'


class InProcessRecording:
    """One session: its SessionWriter and bag, the writer thread in front of the bag, the
    stages' drop counts (per :func:`output_group`) when it started, and the outages of its
    topics (``outage_periods``; ``on_outage`` is told of each one as it ends). Thread-safe
    (the stages write from their threads); ``clock``: wall time in ns."""

    def __init__(self, writer: SessionWriter, bag: BagWriter, drops: Mapping[str, int],
                 on_error: Callable[[str, BaseException], None],
                 outage_periods: float = OUTAGE_PERIODS,
                 on_outage: Callable[[Outage], None] | None = None,
                 clock: Callable[[], int] = time.time_ns) -> None:
        self.writer = writer
        self.bag = bag
        self.queue = QueuedBagWriter(bag, on_error)
        self.folder = writer.folder
        self.drops_at_start = dict(drops)
        self.outages = OutageTracker(outage_periods)
        self._outages_lock = threading.Lock()
        self._on_outage = on_outage
        self._clock = clock
        self._qos = {False: (bag_qos('reliable'),),
                     True: (bag_qos('reliable', 'transient_local', depth=1),)}

    def write(self, topic: str, msgtype: str, data: bytes, latched: bool = False) -> None:
        """Queue one serialized message, received now (StereofasError once finished)."""
        now = self._clock()
        with self._outages_lock:
            gap = self.outages.observe(topic, now)
        if gap is not None and self._on_outage is not None:
            self._on_outage(gap)
        self.queue.put(topic, msgtype, data, now, self._qos[latched])

    def finish(self, drops: Mapping[str, int], reason: str | None = None) -> tuple[bool, str]:
        """Write what is queued, then complete session.yaml with every topic's count and the
        frames the stages dropped since the start (``drops``: the counts now); ``reason``:
        why the session ended by itself. Returns (ok, what recorder/stop answers)."""
        self.queue.close()  # everything the stages handed over is in the bag
        dropped = {k: drops[k] - self.drops_at_start[k] for k in drops}
        with self._outages_lock:
            gaps = self.outages.summary()
            outages = [o.as_dict() for o in self.outages.outages]
        topics: dict[str, dict[str, Any]] = {
            t: {'type': s.msgtype, 'count': s.count, 'dropped': dropped.get(output_group(t), 0),
                'first_ns': s.first_ns, 'last_ns': s.last_ns, **gaps.get(t, NO_OUTAGE)}
            for t, s in self.bag.stats.items()}
        try:
            self.writer.finish(topics, **stop_section(reason), outages=outages)
        except (StereofasError, OSError) as exc:
            return False, f'session {self.folder} stopped with an error: {exc}'
        return True, session_summary(self.folder, topics)
