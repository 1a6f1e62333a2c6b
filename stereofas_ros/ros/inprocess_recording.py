"""A session recorded by the node that publishes its messages (the one-process acquisition):
the bytes it publishes, as they are, written by the bag's own thread, so that a pipeline
stage never waits for the file."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from stereofas_ros.bag import BagWriter, QueuedBagWriter
from stereofas_ros.bag import make_qos as bag_qos
from stereofas_ros.contract import EXTRINSICS_TOPIC
from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.recording import session_summary, stop_section
from stereofas_ros.session import SessionWriter


def output_group(topic: str) -> str:
    """Which stage's output a topic is: 'raw', 'depth' or 'aligned' (the latched extrinsics
    are none of them: '')."""
    if topic.endswith(EXTRINSICS_TOPIC):
        return ''
    return 'aligned' if '/aligned/' in topic else 'depth' if '/depth/' in topic else 'raw'


class InProcessRecording:
    """One session: its SessionWriter and bag, the writer thread in front of the bag, and the
    stages' drop counts (per :func:`output_group`) when it started."""

    def __init__(self, writer: SessionWriter, bag: BagWriter, drops: Mapping[str, int],
                 on_error: Callable[[str, BaseException], None]) -> None:
        self.writer = writer
        self.bag = bag
        self.queue = QueuedBagWriter(bag, on_error)
        self.folder = writer.folder
        self.drops_at_start = dict(drops)
        self._qos = {False: (bag_qos('reliable'),),
                     True: (bag_qos('reliable', 'transient_local', depth=1),)}

    def write(self, topic: str, msgtype: str, data: bytes, latched: bool = False) -> None:
        """Queue one serialized message, received now (StereofasError once finished)."""
        self.queue.put(topic, msgtype, data, time.time_ns(), self._qos[latched])

    def finish(self, drops: Mapping[str, int], reason: str | None = None) -> tuple[bool, str]:
        """Write what is queued, then complete session.yaml with every topic's count and the
        frames the stages dropped since the start (``drops``: the counts now); ``reason``:
        why the session ended by itself. Returns (ok, what recorder/stop answers)."""
        self.queue.close()  # everything the stages handed over is in the bag
        dropped = {k: drops[k] - self.drops_at_start[k] for k in drops}
        topics: dict[str, dict[str, Any]] = {
            t: {'type': s.msgtype, 'count': s.count, 'dropped': dropped.get(output_group(t), 0),
                'first_ns': s.first_ns, 'last_ns': s.last_ns}
            for t, s in self.bag.stats.items()}
        try:
            self.writer.finish(topics, **stop_section(reason))
        except (StereofasError, OSError) as exc:
            return False, f'session {self.folder} stopped with an error: {exc}'
        return True, session_summary(self.folder, topics)
