"""Pairing two free-running streams by capture time (pure).

Each stream gives (time_ns, frame) in order. Two frames pair when their times are within
``tolerance_ns``; otherwise the older one can have no partner any more (the other stream
has moved past it): it is dropped and counted, and the next one of its stream is read.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

Timed = tuple[int, Any]


class Pairer:
    """Pairs frames of streams ``a`` and ``b`` (``read_a`` / ``read_b`` give the next
    (time_ns, frame), or raise). ``dropped`` counts the frames left without a partner."""

    def __init__(self, read_a: Callable[[], Timed], read_b: Callable[[], Timed],
                 tolerance_ns: int, max_drops: int = 30) -> None:
        self.read = (read_a, read_b)
        self.tolerance_ns = int(tolerance_ns)
        self.max_drops = max_drops
        self.dropped = [0, 0]
        self._held: list[Timed | None] = [None, None]  # a frame kept for the next pair

    def _next(self, i: int) -> Timed:
        held, self._held[i] = self._held[i], None
        return held if held is not None else self.read[i]()

    def next_pair(self) -> tuple[Timed, Timed] | None:
        """The next pair, or None after ``max_drops`` frames without one (both frames are
        kept for the next call). A read that raises leaves the other frame held."""
        a = self._next(0)
        try:
            b = self._next(1)
        except Exception:
            self._held[0] = a
            raise
        for _ in range(self.max_drops):
            if abs(a[0] - b[0]) <= self.tolerance_ns:
                return a, b
            older = 0 if a[0] < b[0] else 1
            self.dropped[older] += 1
            keep = b if older == 0 else a
            try:
                new = self.read[older]()
            except Exception:
                self._held[1 - older] = keep
                raise
            a, b = (new, keep) if older == 0 else (keep, new)
        self._held = [a, b]  # the next call goes on from these
        return None
