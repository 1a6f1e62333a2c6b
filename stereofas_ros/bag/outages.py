"""Outages of recorded streams: a topic silent for more than ``periods`` of its own rate, or
whose publisher restarted (a new publisher after the old one went quiet). A recorder counts
sequence gaps as drops (:class:`~stereofas_ros.bag.sequence.SequenceTracker`); an outage is
what sequence numbers cannot see: the messages that were never published, or published by a
publisher that is gone. Each is kept as data (session.yaml) with an estimate of the messages
missing, so that a gap in a recording is never silent.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass, field
from statistics import median
from typing import Any

OUTAGE_PERIODS = 5  # silent for more than this many periods: an outage
MIN_OUTAGE_S = 0.2  # and for at least this long (a slow topic's jitter is no outage)
MAX_KEPT = 100  # outages listed per recording (all are counted)
_INTERVALS = 20  # intervals the period is the median of


@dataclass(frozen=True)
class Outage:
    """One gap in a topic: from the last message before it to the first after it."""

    topic: str
    start_ns: int
    end_ns: int
    missed: int  # estimated messages missing (gap / period - 1)
    cause: str  # 'silent' or 'publisher restart'

    @property
    def seconds(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def describe(self) -> str:
        """The one line a recorder logs when it ends."""
        return (f'outage on {self.topic}: {self.seconds:.2f} s ({self.cause}), about'
                f' {self.missed} messages missing')

    def as_dict(self) -> dict[str, Any]:
        return {'topic': self.topic, 'start_ns': self.start_ns, 'end_ns': self.end_ns,
                'seconds': round(self.seconds, 3), 'missed': self.missed, 'cause': self.cause}


@dataclass
class _Publisher:
    last_ns: int
    intervals: deque[int] = field(default_factory=lambda: deque(maxlen=_INTERVALS))

    @property
    def period_ns(self) -> float | None:
        return median(self.intervals) if len(self.intervals) >= 3 else None


@dataclass
class _Stream:
    last_ns: int | None = None
    last_publisher: Hashable = None
    publishers: dict[Hashable, _Publisher] = field(default_factory=dict)
    outages: int = 0
    missed: int = 0
    seconds: float = 0.0


class OutageTracker:
    """Per topic, from the receive time (and publisher) of every message: the outages.

    The period is each publisher's own (median of its last intervals), so that a topic with
    several publishers (``/diagnostics``) is judged by each one's rate; a gap is the time
    since the topic's last message, judged by the period of the publisher that sent it (the
    one expected to go on). A gap after which another publisher goes on is a publisher
    restart. Not thread-safe (one recorder callback at a time)."""

    def __init__(self, periods: float = OUTAGE_PERIODS, min_gap_s: float = MIN_OUTAGE_S
                 ) -> None:
        self.periods = float(periods)
        self.min_gap_ns = int(min_gap_s * 1e9)
        self._streams: dict[str, _Stream] = {}
        self.outages: list[Outage] = []  # the first MAX_KEPT

    def observe(self, topic: str, t_ns: int, publisher: Hashable = None) -> Outage | None:
        """One message of ``topic`` received at ``t_ns`` from ``publisher`` (a key, e.g. the
        publisher gid; None: unknown). Returns the outage that it ends, if any."""
        s = self._streams.setdefault(topic, _Stream())
        last, expected = s.last_ns, s.publishers.get(s.last_publisher)
        outage = None
        if last is not None and expected is not None:
            gap = t_ns - last
            period = expected.period_ns
            if period and gap > self.periods * period and gap >= self.min_gap_ns:
                restarted = publisher != s.last_publisher
                outage = Outage(topic, last, t_ns, max(0, round(gap / period) - 1),
                                'publisher restart' if restarted else 'silent')
                s.outages += 1
                s.missed += outage.missed
                s.seconds += outage.seconds
                if len(self.outages) < MAX_KEPT:
                    self.outages.append(outage)
        pub = s.publishers.get(publisher)
        if pub is None:
            s.publishers[publisher] = _Publisher(t_ns)
        else:
            if t_ns > pub.last_ns and not (outage and outage.cause == 'silent'):
                pub.intervals.append(t_ns - pub.last_ns)
            pub.last_ns = t_ns
        s.last_ns, s.last_publisher = t_ns, publisher
        return outage

    def summary(self) -> dict[str, dict[str, Any]]:
        """topic -> {'outages', 'missed', 'outage_s'} (topics without one: zeros)."""
        return {t: {'outages': s.outages, 'missed': s.missed,
                    'outage_s': round(s.seconds, 3)} for t, s in self._streams.items()}

    @property
    def count(self) -> int:
        return sum(s.outages for s in self._streams.values())
