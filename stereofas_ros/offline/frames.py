"""A bag's messages grouped into frames by capture stamp (one capture, one stamp)."""

from __future__ import annotations

import bisect
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Literal

from stereofas_ros.errors import BagError

MAX_PENDING_FRAMES = 32


def header_stamp_ns(raw: bytes | memoryview) -> int:
    """header.stamp (ns) of a serialized message that starts with a std_msgs/Header."""
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        raise BagError(f'expected a CDR message starting with a header, got {bytes(raw[:12])!r}')
    order: Literal['little', 'big'] = 'little' if raw[1] == 1 else 'big'
    sec = int.from_bytes(raw[4:8], order, signed=True)
    return sec * 1_000_000_000 + int.from_bytes(raw[8:12], order)


@dataclass
class Frame:
    """One capture: its messages (relative topic -> serialized CDR) sharing ``stamp_ns``.

    index: 0-based position in the bag. log_ns: the latest bag (receive) time among them.
    """

    index: int
    stamp_ns: int
    log_ns: int
    messages: dict[str, bytes] = field(default_factory=dict)


class FrameGrouper:
    """Groups messages of the frame topics by header stamp, in stamp order.

    A frame is handed out once every expected topic has either delivered its message or
    already delivered a later stamp (each topic arrives in stamp order), or when more than
    ``max_pending`` frames wait (bounded memory). A message older than a frame already
    handed out, or a second one of a topic for the same stamp, is not grouped (``late``).
    """

    def __init__(self, expected: Collection[str], max_pending: int = MAX_PENDING_FRAMES) -> None:
        self.expected = frozenset(expected)
        self.max_pending = max_pending
        self._pending: dict[int, Frame] = {}
        self._stamps: list[int] = []  # sorted pending stamps
        self._last: dict[str, int] = {}
        self._emitted_until: int | None = None
        self._count = 0
        self.late = 0

    @property
    def pending_log_ns(self) -> int | None:
        """A lower bound of the log time of any frame still to come out (None: none)."""
        return min((f.log_ns for f in self._pending.values()), default=None)

    def push(self, rel: str, log_ns: int, raw: bytes) -> list[Frame]:
        stamp = header_stamp_ns(raw)
        if self._emitted_until is not None and stamp <= self._emitted_until:
            self.late += 1
            return []
        frame = self._pending.get(stamp)
        if frame is None:
            frame = self._pending[stamp] = Frame(-1, stamp, log_ns)
            bisect.insort(self._stamps, stamp)
        if rel in frame.messages:
            self.late += 1
            return []
        frame.messages[rel] = raw
        frame.log_ns = max(frame.log_ns, log_ns)
        self._last[rel] = max(self._last.get(rel, stamp), stamp)
        out = []
        while self._stamps:
            head = self._pending[self._stamps[0]]
            if not (len(self._stamps) > self.max_pending or self._ready(head)):
                break
            out.append(self._pop())
        return out

    def _ready(self, frame: Frame) -> bool:
        return all(rel in frame.messages or self._last.get(rel, -1) > frame.stamp_ns
                   for rel in self.expected)

    def _pop(self) -> Frame:
        stamp = self._stamps.pop(0)
        frame = self._pending.pop(stamp)
        frame.index = self._count
        self._count += 1
        self._emitted_until = stamp
        return frame

    def flush(self) -> list[Frame]:
        """The frames still waiting (at the end of the bag), in stamp order."""
        return [self._pop() for _ in range(len(self._stamps))]
