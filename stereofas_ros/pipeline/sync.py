"""Pairing messages of several streams by time stamp (message_filters has no wheel).

Pure Python, no ROS types: a message is ``(stream name, stamp in int nanoseconds, payload)``,
the payload is opaque. Two policies:

- :class:`ExactSynchronizer`: a set is emitted when every stream has delivered a message with
  the same stamp (message_filters' ExactTime). The driver gives one stamp per capture, so
  this is the default.
- :class:`ApproximateSynchronizer`: for sources with different clocks. A simplified
  ApproximateTime: the *pivot* is the latest of the streams' oldest queued stamps (no set can
  be earlier); queued messages older than ``pivot - slop`` can never pair and are dropped; when
  every stream then has a message within ``slop`` of the pivot, the message closest to the
  pivot of each stream forms the set, which is emitted at once.

Both keep at most ``queue_size`` messages per stream; a message that leaves a queue without
being emitted (evicted by the bound, older than an emitted set, or arriving too late) is
counted in :attr:`dropped` for its stream. Streams are assumed to deliver their own messages in
stamp order; a message older than the stream's last emitted stamp is dropped on arrival.
Instances are thread-safe (one lock).
"""

from __future__ import annotations

import bisect
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from stereofas_ros.errors import ConfigError

__all__ = ['ApproximateSynchronizer', 'ExactSynchronizer', 'SyncedSet', 'make_synchronizer']


@dataclass(frozen=True)
class SyncedSet:
    """One emitted set: a message per stream.

    stamp_ns: the common stamp (exact) or the pivot (approximate). stamps: each stream's own
    stamp. items: each stream's payload.
    """

    stamp_ns: int
    stamps: Mapping[str, int]
    items: Mapping[str, Any]

    def __getitem__(self, stream: str) -> Any:
        return self.items[stream]

    @property
    def spread_ns(self) -> int:
        """Latest minus earliest stamp of the set (0 for exact pairing)."""
        return max(self.stamps.values()) - min(self.stamps.values())


class _Base:
    def __init__(self, streams: Iterable[str], queue_size: int = 10) -> None:
        names = list(streams)
        if len(names) < 1 or len(set(names)) != len(names):
            raise ConfigError(f'expected one or more distinct stream names, got {names!r}')
        if not isinstance(queue_size, int) or queue_size < 1:
            raise ConfigError(f'expected queue_size >= 1, got {queue_size!r}')
        self.streams: tuple[str, ...] = tuple(names)
        self.queue_size = queue_size
        self._dropped = dict.fromkeys(names, 0)
        self._emitted = 0
        self._last_ns: dict[str, int | None] = dict.fromkeys(names, None)
        self._lock = threading.Lock()

    @property
    def dropped(self) -> dict[str, int]:
        """Messages per stream that left without being emitted (a copy)."""
        with self._lock:
            return dict(self._dropped)

    @property
    def emitted(self) -> int:
        """Number of sets emitted so far."""
        return self._emitted

    def _check(self, stream: str, stamp_ns: int) -> None:
        if stream not in self._dropped:
            raise ConfigError(f'expected a stream in {list(self.streams)}, got {stream!r}')
        if not isinstance(stamp_ns, int) or isinstance(stamp_ns, bool) or stamp_ns < 0:
            raise ConfigError(f'expected a stamp as int nanoseconds >= 0, got {stamp_ns!r}')

    def _late(self, stream: str, stamp_ns: int) -> bool:
        last = self._last_ns[stream]
        if last is not None and stamp_ns <= last:
            self._dropped[stream] += 1
            return True
        return False


class ExactSynchronizer(_Base):
    """Emit a set when every stream has a message with the same stamp.

    When a set is emitted, queued messages older than it are dropped (counted): with streams
    delivered in stamp order they can no longer be completed.
    """

    def __init__(self, streams: Iterable[str], queue_size: int = 10) -> None:
        super().__init__(streams, queue_size)
        # stamp -> {stream: payload}; per stream the queued stamps in arrival order
        self._pending: dict[int, dict[str, Any]] = {}
        self._queued: dict[str, list[int]] = {s: [] for s in self.streams}

    def push(self, stream: str, stamp_ns: int, payload: Any) -> list[SyncedSet]:
        """Add a message; returns the sets it completes (zero or one)."""
        self._check(stream, stamp_ns)
        with self._lock:
            if self._late(stream, stamp_ns):
                return []
            entry = self._pending.setdefault(stamp_ns, {})
            if stream in entry:  # the same stamp twice: the newer payload replaces the older
                self._dropped[stream] += 1
            else:
                q = self._queued[stream]
                q.append(stamp_ns)
                if len(q) > self.queue_size:
                    self._remove(stream, q[0])
                    self._dropped[stream] += 1
            entry[stream] = payload
            if len(entry) < len(self.streams):
                return []
            del self._pending[stamp_ns]
            for s in self.streams:
                self._queued[s].remove(stamp_ns)
                self._last_ns[s] = stamp_ns
            for old in [t for t in self._pending if t < stamp_ns]:
                for s in self._pending.pop(old):
                    self._queued[s].remove(old)
                    self._dropped[s] += 1
            self._emitted += 1
            return [SyncedSet(stamp_ns, dict.fromkeys(self.streams, stamp_ns),
                              {s: entry[s] for s in self.streams})]

    def _remove(self, stream: str, stamp_ns: int) -> None:
        self._queued[stream].remove(stamp_ns)
        entry = self._pending[stamp_ns]
        del entry[stream]
        if not entry:
            del self._pending[stamp_ns]

    @property
    def pending(self) -> dict[str, int]:
        """Queued messages per stream."""
        with self._lock:
            return {s: len(q) for s, q in self._queued.items()}


class ApproximateSynchronizer(_Base):
    """Emit a set when every stream has a message within ``slop_ns`` of the pivot (see the
    module docstring). ``slop_ns`` >= 0; 0 pairs equal stamps only."""

    def __init__(self, streams: Iterable[str], slop_ns: int, queue_size: int = 10) -> None:
        super().__init__(streams, queue_size)
        if not isinstance(slop_ns, int) or slop_ns < 0:
            raise ConfigError(f'expected slop_ns as an int >= 0, got {slop_ns!r}')
        self.slop_ns = slop_ns
        self._stamps: dict[str, list[int]] = {s: [] for s in self.streams}
        self._payloads: dict[str, list[Any]] = {s: [] for s in self.streams}

    def push(self, stream: str, stamp_ns: int, payload: Any) -> list[SyncedSet]:
        """Add a message; returns the sets that can be emitted now (in stamp order)."""
        self._check(stream, stamp_ns)
        with self._lock:
            if self._late(stream, stamp_ns):
                return []
            stamps, payloads = self._stamps[stream], self._payloads[stream]
            i = bisect.bisect_right(stamps, stamp_ns)
            stamps.insert(i, stamp_ns)
            payloads.insert(i, payload)
            if len(stamps) > self.queue_size:
                self._pop(stream, 1)
            return self._emit_all()

    def _pop(self, stream: str, n: int) -> None:
        """Drop the n oldest queued messages of a stream (counted)."""
        del self._stamps[stream][:n]
        del self._payloads[stream][:n]
        self._dropped[stream] += n

    def _emit_all(self) -> list[SyncedSet]:
        out = []
        slop = self.slop_ns
        while all(self._stamps[s] for s in self.streams):
            pivot = max(self._stamps[s][0] for s in self.streams)
            changed = False
            for s in self.streams:  # what is older than pivot - slop can never pair
                n = bisect.bisect_left(self._stamps[s], pivot - slop)
                if n:
                    self._pop(s, n)
                    changed = True
            if changed:
                continue  # a queue may be empty now, or the pivot moved
            pick = {}
            for s in self.streams:
                st = self._stamps[s]
                j = bisect.bisect_left(st, pivot)
                best = min((k for k in (j - 1, j) if 0 <= k < len(st)),
                           key=lambda k, st=st: (abs(st[k] - pivot), k))
                pick[s] = best
            if any(abs(self._stamps[s][k] - pivot) > slop for s, k in pick.items()):
                break  # cannot happen after the drops above; kept as a guard
            stamps = {s: self._stamps[s][k] for s, k in pick.items()}
            items = {s: self._payloads[s][k] for s, k in pick.items()}
            for s, k in pick.items():
                self._dropped[s] += k  # older messages skipped over
                del self._stamps[s][:k + 1]
                del self._payloads[s][:k + 1]
                self._last_ns[s] = stamps[s]
            self._emitted += 1
            out.append(SyncedSet(pivot, stamps, items))
        return out

    @property
    def pending(self) -> dict[str, int]:
        """Queued messages per stream."""
        with self._lock:
            return {s: len(q) for s, q in self._stamps.items()}


def make_synchronizer(streams: Iterable[str], queue_size: int = 10, slop_s: float = 0.0
                      ) -> ExactSynchronizer | ApproximateSynchronizer:
    """Exact pairing for ``slop_s == 0`` (the default), approximate pairing within
    ``slop_s`` seconds otherwise (a node's ``sync.slop`` parameter)."""
    if not (slop_s >= 0.0):
        raise ConfigError(f'expected slop_s >= 0 (seconds, 0 = exact), got {slop_s!r}')
    if slop_s == 0.0:
        return ExactSynchronizer(streams, queue_size)
    return ApproximateSynchronizer(streams, int(round(slop_s * 1e9)), queue_size)
