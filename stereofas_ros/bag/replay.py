"""What a replay needs besides the reader: a replay clock (rate, pause, resume) and the
selection and remapping of topics."""

from __future__ import annotations

import fnmatch
import threading
import time
from collections.abc import Callable, Iterable, Sequence

from stereofas_ros.contract import DIAGNOSTICS_TOPIC
from stereofas_ros.errors import ConfigError


class ReplayClock:
    """Maps bag time to wall time for a replay at ``rate``, with pause/resume and live rate
    changes: ``wall(t) = anchor_wall + (t - anchor_bag) / 1e9 / rate`` (monotonic seconds).
    Thread-safe (services pause it while a player thread waits on it)."""

    def __init__(self, start_ns: int, rate: float = 1.0, *, paused: bool = False,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._lock = threading.Lock()
        self._rate = self._check_rate(rate)
        self._anchor_bag = int(start_ns)
        self._anchor_wall = clock()
        self._paused = bool(paused)

    @staticmethod
    def _check_rate(rate: float) -> float:
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate > 0 \
                or rate == float('inf'):
            raise ConfigError(f'expected a replay rate > 0, got {rate!r}')
        return float(rate)

    @property
    def rate(self) -> float:
        return self._rate

    @property
    def paused(self) -> bool:
        return self._paused

    def _bag_now(self) -> int:
        if self._paused:
            return self._anchor_bag
        return self._anchor_bag + int((self._clock() - self._anchor_wall) * self._rate * 1e9)

    def bag_now(self) -> int:
        """The bag time being played now (ns)."""
        with self._lock:
            return self._bag_now()

    def delay(self, t_ns: int) -> float | None:
        """Seconds of wall time until bag time ``t_ns`` is due (<= 0: due); None while
        paused."""
        with self._lock:
            if self._paused:
                return None
            due = self._anchor_wall + (t_ns - self._anchor_bag) / 1e9 / self._rate
            return due - self._clock()

    def pause(self) -> bool:
        """Stop the bag time; False if it was already paused."""
        with self._lock:
            if self._paused:
                return False
            self._anchor_bag = self._bag_now()
            self._paused = True
            return True

    def resume(self) -> bool:
        """Let the bag time run on from where it stopped; False if it was not paused."""
        with self._lock:
            if not self._paused:
                return False
            self._anchor_wall = self._clock()
            self._paused = False
            return True

    def set_rate(self, rate: float) -> None:
        with self._lock:
            rate = self._check_rate(rate)
            self._anchor_bag = self._bag_now()
            self._anchor_wall = self._clock()
            self._rate = rate

    def restart(self, start_ns: int) -> None:
        """Start over at bag time ``start_ns`` now (loops); keeps the paused state."""
        with self._lock:
            self._anchor_bag = int(start_ns)
            self._anchor_wall = self._clock()


ALL_TOPICS = 'all'


def select_topics(available: Iterable[str], selection: Sequence[str]) -> list[str]:
    """The topics of ``available`` named by ``selection``: exact names or fnmatch patterns
    (``/camera/rgb/*``); empty, ``['']`` or ``['all']`` selects everything but the recorded
    ``/diagnostics`` (old statuses of nodes long gone would mix with the live ones: name it to
    replay it). Raises :class:`ConfigError` for an entry that matches nothing (listing what
    there is)."""
    topics = sorted(available)
    wanted = [s for s in selection if s]
    if not wanted or wanted == [ALL_TOPICS]:
        return [t for t in topics if t != DIAGNOSTICS_TOPIC]
    chosen: list[str] = []
    for entry in wanted:
        hits = [t for t in topics if t == entry or fnmatch.fnmatchcase(t, entry)]
        if not hits:
            raise ConfigError(f'expected topics of the bag ({", ".join(topics)}), got'
                              f' {entry!r} matching none')
        chosen += [t for t in hits if t not in chosen]
    return sorted(chosen)


def parse_remaps(entries: Sequence[str]) -> dict[str, str]:
    """``['from:=to', ...]`` -> ``{from: to}``; empty strings are ignored. Raises
    :class:`ConfigError` for a malformed entry or a topic remapped twice."""
    out: dict[str, str] = {}
    for entry in entries:
        if not entry:
            continue
        src, sep, dst = entry.partition(':=')
        src, dst = src.strip(), dst.strip()
        if not sep or not src or not dst or ':=' in dst or any(c.isspace() for c in src + dst):
            raise ConfigError(f"expected a remapping 'from:=to', got {entry!r}")
        if src in out:
            raise ConfigError(f'expected each topic remapped once, got {src} twice')
        out[src] = dst
    return out
