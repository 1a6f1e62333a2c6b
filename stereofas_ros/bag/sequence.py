"""Drop counting from publication sequence numbers (what a recorder reports per topic)."""

from __future__ import annotations

from collections.abc import Hashable

from stereofas_ros.errors import BagError

# rmw reports this publication sequence number when the middleware does not support them.
SEQUENCE_NUMBER_UNSUPPORTED = 2**64 - 1


class SequenceTracker:
    """Count received and dropped messages per topic from publication sequence numbers.

    Sequence numbers are tracked per (topic, publisher) since each publisher counts on its
    own. A jump from s to s + 1 + n counts n drops; a number that does not increase (the
    publisher restarted) starts over without counting; ``None`` (or the rmw "unsupported"
    value) only counts the message as received.
    """

    def __init__(self) -> None:
        self._last: dict[tuple[str, Hashable], int] = {}
        self._received: dict[str, int] = {}
        self._dropped: dict[str, int] = {}

    def observe(self, topic: str, publisher_key: Hashable, seq: int | None) -> int:
        """Record one received message; return the drops it revealed."""
        self._received[topic] = self._received.get(topic, 0) + 1
        self._dropped.setdefault(topic, 0)
        if seq is None or seq == SEQUENCE_NUMBER_UNSUPPORTED:
            return 0
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
            raise BagError(f'expected an integer sequence number >= 0 or None, got {seq!r}')
        key = (topic, publisher_key)
        last = self._last.get(key)
        self._last[key] = seq
        if last is None or seq <= last:
            return 0
        gap = seq - last - 1
        self._dropped[topic] += gap
        return gap

    def received(self, topic: str) -> int:
        return self._received.get(topic, 0)

    def dropped(self, topic: str) -> int:
        return self._dropped.get(topic, 0)

    def summary(self) -> dict[str, dict[str, int]]:
        """topic -> {'received': n, 'dropped': n}."""
        return {t: {'received': n, 'dropped': self._dropped.get(t, 0)}
                for t, n in sorted(self._received.items())}
