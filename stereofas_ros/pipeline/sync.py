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

Time going backwards (a replay that loops or restarts, a source that restarts with its own
clock): a stream whose stamp is older than the newest it delivered by more than
``reset_after_ns`` (default :data:`RESET_AFTER_NS`) has started a new timeline. The first
stream that shows it resets the synchroniser: every queued message of the old timeline (newer
than the jump's stamp plus the threshold) is dropped (counted) and the "last emitted" marks are
forgotten, so the new timeline pairs as the first one did; the reset is counted in
:attr:`resets` and :meth:`take_reset` hands it out once, for one log line. Streams that were
still ahead, in the old timeline, follow when their own stamps jump back: each then drops only
its own old-timeline messages (stragglers delivered between the reset and its jump) and no
second reset is counted. (A stream whose one stamp ran ahead, e.g. from another capture, and
then came back also resets: the other streams' messages near the new stamp are kept and
pair.) A small reorder within a stream (jitter within a period) is not a reset.
"""

from __future__ import annotations

import bisect
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from stereofas_ros.errors import ConfigError

__all__ = ['RESET_AFTER_NS', 'ApproximateSynchronizer', 'ExactSynchronizer', 'SyncedSet',
           'TimelineReset', 'make_synchronizer']

# A stream's stamp older than its newest by more than this starts a new timeline: 0.1 s is
# three periods at 30 fps, far beyond the reorder of one publisher's messages, and shorter
# than any bag one would loop.
RESET_AFTER_NS = 100_000_000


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


@dataclass(frozen=True)
class TimelineReset:
    """A reset of a synchroniser: ``stream`` delivered ``stamp_ns`` after ``newest_ns`` (its
    newest stamp until then); ``cleared``: queued messages dropped by the reset; ``count``:
    resets so far, this one included."""

    stream: str
    newest_ns: int
    stamp_ns: int
    cleared: int
    count: int

    def describe(self) -> str:
        """One log line."""
        back = (self.newest_ns - self.stamp_ns) / 1e9
        return (f'time went back {back:.3f} s on {self.stream} (stamp {self.stamp_ns / 1e9:.3f}'
                f' s after {self.newest_ns / 1e9:.3f} s): a new timeline, pairing restarted'
                f' ({self.cleared} queued messages dropped; reset {self.count})')


class _Base:
    def __init__(self, streams: Iterable[str], queue_size: int = 10,
                 reset_after_ns: int = RESET_AFTER_NS) -> None:
        names = list(streams)
        if len(names) < 1 or len(set(names)) != len(names):
            raise ConfigError(f'expected one or more distinct stream names, got {names!r}')
        if not isinstance(queue_size, int) or queue_size < 1:
            raise ConfigError(f'expected queue_size >= 1, got {queue_size!r}')
        if not isinstance(reset_after_ns, int) or reset_after_ns < 0:
            raise ConfigError(f'expected reset_after_ns as an int >= 0, got {reset_after_ns!r}')
        self.streams: tuple[str, ...] = tuple(names)
        self.queue_size = queue_size
        self.reset_after_ns = reset_after_ns
        self._dropped = dict.fromkeys(names, 0)
        self._emitted = 0
        self._last_ns: dict[str, int | None] = dict.fromkeys(names, None)
        # Time going backwards: each stream's newest stamp, and the timeline it is on
        # (self._timeline is the newest one; a stream behind it has not jumped back yet).
        self._newest_ns: dict[str, int | None] = dict.fromkeys(names, None)
        self._stream_timeline = dict.fromkeys(names, 0)
        self._timeline = 0
        self._reset: TimelineReset | None = None
        self._lock = threading.Lock()

    @property
    def resets(self) -> int:
        """Times a new timeline was seen (time went backwards)."""
        return self._timeline

    def take_reset(self) -> TimelineReset | None:
        """The reset of the last :meth:`push` calls not yet taken, once (then None)."""
        with self._lock:
            reset, self._reset = self._reset, None
            return reset

    def _clear(self, stream: str, above_ns: int) -> int:
        """Drop a stream's queued messages newer than ``above_ns`` (counted); returns how
        many."""
        raise NotImplementedError

    def _new_timeline(self, stream: str, stamp_ns: int) -> None:
        """Follow time going backwards on ``stream`` (see the module docstring)."""
        newest = self._newest_ns[stream]
        if newest is None:  # the stream's first message: it is on the newest timeline
            self._newest_ns[stream] = stamp_ns
            self._stream_timeline[stream] = self._timeline
            return
        if stamp_ns >= newest - self.reset_after_ns:
            self._newest_ns[stream] = max(stamp_ns, newest)
            return
        self._newest_ns[stream] = stamp_ns
        # What lies beyond the jump's stamp (plus the threshold) is of the old timeline.
        old_from = stamp_ns + self.reset_after_ns
        if self._stream_timeline[stream] < self._timeline:  # joins the reset of another stream
            self._stream_timeline[stream] = self._timeline
            self._clear(stream, old_from)
            self._last_ns[stream] = None
            return
        self._timeline += 1
        for s in self.streams:  # streams not ahead of the jump are on the new timeline already
            n = self._newest_ns[s]
            if s == stream or (n is not None and n <= old_from):
                self._stream_timeline[s] = self._timeline
        cleared = sum(self._clear(s, old_from) for s in self.streams)
        self._last_ns = dict.fromkeys(self.streams, None)
        self._reset = TimelineReset(stream, newest, stamp_ns, cleared, self._timeline)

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

    def __init__(self, streams: Iterable[str], queue_size: int = 10,
                 reset_after_ns: int = RESET_AFTER_NS) -> None:
        super().__init__(streams, queue_size, reset_after_ns)
        # stamp -> {stream: payload}; per stream the queued stamps in arrival order
        self._pending: dict[int, dict[str, Any]] = {}
        self._queued: dict[str, list[int]] = {s: [] for s in self.streams}

    def push(self, stream: str, stamp_ns: int, payload: Any) -> list[SyncedSet]:
        """Add a message; returns the sets it completes (zero or one)."""
        self._check(stream, stamp_ns)
        with self._lock:
            self._new_timeline(stream, stamp_ns)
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

    def _clear(self, stream: str, above_ns: int) -> int:
        old = [t for t in self._queued[stream] if t > above_ns]
        for stamp in old:
            self._remove(stream, stamp)
        self._dropped[stream] += len(old)
        return len(old)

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

    def __init__(self, streams: Iterable[str], slop_ns: int, queue_size: int = 10,
                 reset_after_ns: int = RESET_AFTER_NS) -> None:
        super().__init__(streams, queue_size, reset_after_ns)
        if not isinstance(slop_ns, int) or slop_ns < 0:
            raise ConfigError(f'expected slop_ns as an int >= 0, got {slop_ns!r}')
        self.slop_ns = slop_ns
        self._stamps: dict[str, list[int]] = {s: [] for s in self.streams}
        self._payloads: dict[str, list[Any]] = {s: [] for s in self.streams}

    def push(self, stream: str, stamp_ns: int, payload: Any) -> list[SyncedSet]:
        """Add a message; returns the sets that can be emitted now (in stamp order)."""
        self._check(stream, stamp_ns)
        with self._lock:
            self._new_timeline(stream, stamp_ns)
            if self._late(stream, stamp_ns):
                return []
            stamps, payloads = self._stamps[stream], self._payloads[stream]
            i = bisect.bisect_right(stamps, stamp_ns)
            stamps.insert(i, stamp_ns)
            payloads.insert(i, payload)
            if len(stamps) > self.queue_size:
                self._pop(stream, 1)
            return self._emit_all()

    def _clear(self, stream: str, above_ns: int) -> int:
        stamps, payloads = self._stamps[stream], self._payloads[stream]
        keep = bisect.bisect_right(stamps, above_ns)  # sorted: the old timeline is the tail
        n = len(stamps) - keep
        del stamps[keep:]
        del payloads[keep:]
        self._dropped[stream] += n
        return n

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
                near = [k for k in (j - 1, j) if 0 <= k < len(st)]
                best = min(near, key=lambda k: (abs(st[k] - pivot), k))  # noqa: B023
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


def make_synchronizer(streams: Iterable[str], queue_size: int = 10, slop_s: float = 0.0,
                      reset_after_s: float = RESET_AFTER_NS / 1e9
                      ) -> ExactSynchronizer | ApproximateSynchronizer:
    """Exact pairing for ``slop_s == 0`` (the default), approximate pairing within
    ``slop_s`` seconds otherwise (a node's ``sync.slop`` parameter); a stream going back in
    time by more than ``reset_after_s`` starts a new timeline."""
    if not (slop_s >= 0.0):
        raise ConfigError(f'expected slop_s >= 0 (seconds, 0 = exact), got {slop_s!r}')
    if not (reset_after_s >= 0.0):
        raise ConfigError(f'expected reset_after_s >= 0 (seconds), got {reset_after_s!r}')
    reset_ns = int(round(reset_after_s * 1e9))
    if slop_s == 0.0:
        return ExactSynchronizer(streams, queue_size, reset_ns)
    return ApproximateSynchronizer(streams, int(round(slop_s * 1e9)), queue_size, reset_ns)
