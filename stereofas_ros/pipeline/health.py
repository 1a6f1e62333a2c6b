"""Stream health for ``/diagnostics``: rates, drops, latencies, stage times, queue depths,
process CPU, and the level rule. Pure (no ROS): the clocks are injected, so that tests drive
them and a node passes its ROS clock for latencies.

A :class:`Health` holds named groups (:class:`StreamHealth`), one per stream a node publishes
or receives (or per stage that belongs to no stream). A node calls, per message::

    rgb = health.stream('rgb/image_raw', expected_hz=30.0)
    rgb.tick(stamp_ns)              # one message; latency = wall clock now - stamp_ns
    with health.stage('depth', stream='depth/image_raw'):
        ...                         # the stage's time, p50/p95 over the window
    health.set_queue('sync', 3, stream='aligned/depth/image_raw')
    health.count_drop('rgb/image_raw')

and once a period :meth:`Health.report`, which :func:`judge` turns into a level:

- ERROR: a stream that had messages has been silent for ``stall_timeout_s`` (the longer of
  ``stall_s`` and ``stall_periods`` expected periods);
- WARN: a stream that never had a message; a rate under ``min_rate_fraction`` of the expected
  rate; a latency p95 (or a stage's p95) over ``latency_budget_ms``; drops in the last window;
- OK otherwise.

Rates are messages per second over the last ``window_s`` (``(n - 1) / (t_last - t_first)`` of
the n messages in the window, as ``ros2 topic hz``; at least the last 10 messages), on the
monotonic clock. A stream's expected rate is given (a number or a callable read at each
report) or, when it is not, the rate of its input (:meth:`StreamHealth.tick_input`): a stage
that loses frames shows it.
CPU is the process's CPU time over wall time since the previous report, in percent of one
core. :meth:`Health.count_error` counts an unexpected error the node survived (WARN while
one is in the window).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import Literal

import numpy as np

from stereofas_ros.errors import ConfigError

__all__ = ['ErrorFigures', 'Health', 'HealthReport', 'HealthRule', 'Level', 'RateMeter',
           'StreamFigures', 'StreamHealth', 'WindowedSamples', 'cdr_header_stamp_ns', 'judge']

Clock = Callable[[], int]  # nanoseconds
Count = int | Callable[[], int]
Rate = float | Callable[[], float | None] | None
MAX_SAMPLES = 100_000  # per window: a bound on memory whatever the rate


class Level(IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels (STALE is the aggregator's, not ours)."""

    OK = 0
    WARN = 1
    ERROR = 2


LEVEL_NAMES = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
"""Names of the DiagnosticStatus levels, as a viewer shows them (3: STALE)."""
STALE_S = 3.0
"""A status received longer ago than this (s) shows as STALE: its node stopped."""


@dataclass(frozen=True)
class HealthRule:
    """The thresholds of :func:`judge` and the window of the figures.

    min_rate_fraction: WARN under this fraction of the expected rate. latency_budget_ms: WARN
    when a latency or stage p95 is over it (0: no latency check, e.g. for a replay whose
    stamps are old). stall_s, stall_periods: ERROR after this long without a message (the
    longer of the two). window_s: the sliding window of rates, percentiles and recent drops.
    """

    min_rate_fraction: float = 0.95
    latency_budget_ms: float = 100.0
    stall_s: float = 3.0
    stall_periods: float = 5.0
    window_s: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_rate_fraction <= 1.0:
            raise ConfigError(f'expected min_rate_fraction in [0, 1], got'
                              f' {self.min_rate_fraction}')
        for name in ('latency_budget_ms', 'stall_s', 'stall_periods'):
            if getattr(self, name) < 0:
                raise ConfigError(f'expected {name} >= 0, got {getattr(self, name)}')
        if self.window_s <= 0:
            raise ConfigError(f'expected window_s > 0, got {self.window_s}')

    def stall_timeout_s(self, expected_hz: float | None) -> float:
        """Silence (s) after which a stream counts as stopped."""
        if expected_hz:
            return max(self.stall_s, self.stall_periods / expected_hz)
        return self.stall_s


class WindowedSamples:
    """Values with their time (ns), kept for ``window_ns``: percentiles over the window."""

    def __init__(self, window_ns: int) -> None:
        self.window_ns = int(window_ns)
        self._items: deque[tuple[int, float]] = deque(maxlen=MAX_SAMPLES)

    def add(self, t_ns: int, value: float) -> None:
        self._items.append((t_ns, value))

    def values(self, now_ns: int) -> list[float]:
        """The values of the last window (older ones are forgotten)."""
        while self._items and self._items[0][0] <= now_ns - self.window_ns:
            self._items.popleft()
        return [v for _, v in self._items]

    def percentiles(self, now_ns: int) -> tuple[float, float] | None:
        """(p50, p95) of the last window, or None when it is empty."""
        values = self.values(now_ns)
        if not values:
            return None
        p50, p95 = np.percentile(np.asarray(values, dtype=np.float64), (50.0, 95.0))
        return float(p50), float(p95)


class RateMeter:
    """Messages per second over a sliding window of ``window_ns`` (on the receive / publish
    clock). A window holding fewer than ``MIN_TICKS`` messages is topped up with older ones
    (up to ``HORIZON_WINDOWS`` windows back), so that slow streams are measured over several
    periods rather than over two or three jittery ones."""

    MIN_TICKS = 10
    HORIZON_WINDOWS = 5

    def __init__(self, window_ns: int) -> None:
        self.window_ns = int(window_ns)
        self._times: deque[int] = deque(maxlen=MAX_SAMPLES)
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def tick(self, now_ns: int) -> None:
        self._times.append(now_ns)
        self.count += 1
        if self.first_ns is None:
            self.first_ns = now_ns
        self.last_ns = now_ns

    def rate_hz(self, now_ns: int) -> float | None:
        """(n - 1) / (t_last - t_first) of the n ticks measured; 0.0 once silent for longer
        than the window (and two periods), or when fewer than two ticks are left a window
        after the first; None before that (nothing measured yet)."""
        times = self._times
        while times and times[0] <= now_ns - self.HORIZON_WINDOWS * self.window_ns:
            times.popleft()
        while len(times) > self.MIN_TICKS and times[0] <= now_ns - self.window_ns:
            times.popleft()
        if len(times) >= 2 and times[-1] > times[0]:
            rate = (len(times) - 1) * 1e9 / (times[-1] - times[0])
            if now_ns - times[-1] > max(self.window_ns, 2e9 / rate):
                return 0.0
            return rate
        if self.first_ns is None or now_ns - self.first_ns < self.window_ns:
            return None
        return 0.0


@dataclass(frozen=True)
class StreamFigures:
    """What one group measured over the window, and the level :func:`judge` gave it.

    rate_hz, expected_hz, input_hz: messages/s (None: unknown). count: messages so far.
    dropped: lost so far; dropped_recent: of those, in the last window. latency_ms, each
    stage's entry: (p50, p95) in ms, None without samples. silent_s: since the last message
    (None: never had one). queues: name -> depth. is_stream: False for a group of stages only.
    """

    name: str
    is_stream: bool = True
    rate_hz: float | None = None
    expected_hz: float | None = None
    input_hz: float | None = None
    count: int = 0
    dropped: int = 0
    dropped_recent: int = 0
    latency_ms: tuple[float, float] | None = None
    silent_s: float | None = None
    stages: dict[str, tuple[float, float]] = field(default_factory=dict)
    queues: dict[str, int] = field(default_factory=dict)
    level: Level = Level.OK
    message: str = ''

    @property
    def expected(self) -> float | None:
        """The rate the stream should have: the given one, else its input's."""
        return self.expected_hz if self.expected_hz is not None else self.input_hz


def judge(f: StreamFigures, rule: HealthRule) -> tuple[Level, str]:
    """The level and message of one group's figures (see the module docstring)."""
    expected = f.expected
    if f.is_stream:
        if f.count == 0:
            return Level.WARN, 'no messages yet'
        timeout = rule.stall_timeout_s(expected)
        if f.silent_s is not None and f.silent_s > timeout:
            return Level.ERROR, f'stopped: no message for {f.silent_s:.1f} s'
    problems = []
    if expected and f.rate_hz is not None and f.rate_hz < rule.min_rate_fraction * expected:
        problems.append(f'rate {f.rate_hz:.1f} Hz < {rule.min_rate_fraction * 100:g} % of'
                        f' {expected:.1f} Hz')
    budget = rule.latency_budget_ms
    if budget > 0 and f.latency_ms is not None and f.latency_ms[1] > budget:
        problems.append(f'latency p95 {f.latency_ms[1]:.1f} ms > budget {budget:g} ms')
    for stage, (_, p95) in f.stages.items():
        if budget > 0 and p95 > budget:
            problems.append(f'stage {stage} p95 {p95:.1f} ms > budget {budget:g} ms')
    if f.dropped_recent > 0:
        problems.append(f'{f.dropped_recent} dropped in the last {rule.window_s:g} s')
    if problems:
        return Level.WARN, '; '.join(problems)
    return Level.OK, 'OK'


def _read(value: Count) -> int:
    return int(value() if callable(value) else value)


class StreamHealth:
    """The figures of one group (a stream and the stages and queues that go with it)."""

    def __init__(self, name: str, rule: HealthRule, clock: Clock, wall: Clock, *,
                 is_stream: bool = True) -> None:
        self.name = name
        self.rule = rule
        self.is_stream = is_stream
        self.expected_hz: Rate = None
        self.dropped_source: Callable[[], int] | None = None
        self._clock, self._wall = clock, wall
        window = int(rule.window_s * 1e9)
        self._rate = RateMeter(window)
        self._input = RateMeter(window)
        self._latency = WindowedSamples(window)
        self._stages: dict[str, WindowedSamples] = {}
        self._queues: dict[str, Count] = {}
        self._drops = 0
        self._drop_history: deque[tuple[int, int]] = deque()
        self._lock = threading.Lock()

    def tick(self, stamp_ns: int | None = None) -> None:
        """One message published or received; ``stamp_ns`` (its capture stamp, on the wall
        clock's time base) gives a latency sample."""
        now = self._clock()
        wall = self._wall() if stamp_ns is not None else 0
        with self._lock:
            self._rate.tick(now)
            if stamp_ns is not None:
                self._latency.add(now, (wall - stamp_ns) / 1e6)

    def tick_input(self) -> None:
        """One input message (its rate is the expected rate when none is given)."""
        now = self._clock()
        with self._lock:
            self._input.tick(now)

    def drop(self, n: int = 1) -> None:
        """Count ``n`` messages lost (added to what ``dropped_source`` reports)."""
        with self._lock:
            self._drops += int(n)

    def record_stage(self, stage: str, ms: float) -> None:
        now = self._clock()
        with self._lock:
            samples = self._stages.get(stage)
            if samples is None:
                samples = self._stages[stage] = WindowedSamples(int(self.rule.window_s * 1e9))
            samples.add(now, ms)

    @contextmanager
    def stage(self, stage: str) -> Iterator[None]:
        """Time the block as one run of ``stage`` (also when it raises)."""
        t0 = self._clock()
        try:
            yield
        finally:
            self.record_stage(stage, (self._clock() - t0) / 1e6)

    def set_queue(self, queue: str, depth: Count) -> None:
        """A queue's depth: a number, or a callable read at each report."""
        with self._lock:
            self._queues[queue] = depth

    def _expected(self) -> float | None:
        value = self.expected_hz() if callable(self.expected_hz) else self.expected_hz
        return float(value) if value else None

    def figures(self) -> StreamFigures:
        """The figures now, judged by the rule."""
        now = self._clock()
        window = int(self.rule.window_s * 1e9)
        with self._lock:
            dropped = self._drops + (self.dropped_source() if self.dropped_source else 0)
            history = self._drop_history
            if history and dropped < history[-1][1]:
                history.clear()  # the source of the count started over
            history.append((now, dropped))
            while len(history) > 1 and history[1][0] <= now - window:
                history.popleft()
            stages = {}
            for stage, samples in self._stages.items():
                p = samples.percentiles(now)
                if p is not None:
                    stages[stage] = p
            last = self._rate.last_ns
            f = StreamFigures(
                name=self.name, is_stream=self.is_stream, rate_hz=self._rate.rate_hz(now),
                expected_hz=self._expected(), input_hz=self._input.rate_hz(now),
                count=self._rate.count, dropped=dropped,
                dropped_recent=dropped - history[0][1],
                latency_ms=self._latency.percentiles(now),
                silent_s=None if last is None else (now - last) / 1e9,
                stages=stages, queues={q: _read(d) for q, d in self._queues.items()})
        level, message = judge(f, self.rule)
        return replace(f, level=level, message=message)


@dataclass(frozen=True)
class ErrorFigures:
    """Unexpected errors a node survived (an exception out of a callback): how many so far,
    how many in the last window, and the last one's text."""

    count: int = 0
    recent: int = 0
    last: str = ''

    @property
    def level(self) -> Level:
        return Level.WARN if self.recent else Level.OK


@dataclass(frozen=True)
class HealthReport:
    """Every group's figures, the process CPU (percent of one core, None at first) and the
    unexpected errors survived."""

    streams: tuple[StreamFigures, ...]
    cpu_percent: float | None
    errors: ErrorFigures = ErrorFigures()


class Health:
    """The groups of one node (or one process); see the module docstring.

    clock: monotonic ns (rates, stage times). wall: the time base of the stamps (latency).
    process_clock: the process's CPU seconds. Thread-safe.
    """

    def __init__(self, rule: HealthRule | None = None, *, clock: Clock = time.monotonic_ns,
                 wall: Clock = time.time_ns,
                 process_clock: Callable[[], float] = time.process_time) -> None:
        self.rule = rule or HealthRule()
        self._clock, self._wall, self._process = clock, wall, process_clock
        self._groups: dict[str, StreamHealth] = {}
        self._lock = threading.Lock()
        self._cpu_last = (clock(), process_clock())
        self._errors: deque[int] = deque()
        self._error_count = 0
        self._last_error = ''

    def count_error(self, text: str) -> None:
        """One unexpected error survived (see :class:`ErrorFigures`)."""
        with self._lock:
            self._error_count += 1
            self._last_error = text
            self._errors.append(self._clock())

    def errors(self) -> ErrorFigures:
        start = self._clock() - int(self.rule.window_s * 1e9)
        with self._lock:
            while self._errors and self._errors[0] < start:
                self._errors.popleft()
            return ErrorFigures(self._error_count, len(self._errors), self._last_error)

    def _group(self, name: str, is_stream: bool) -> StreamHealth:
        with self._lock:
            group = self._groups.get(name)
            if group is None:
                group = self._groups[name] = StreamHealth(name, self.rule, self._clock,
                                                          self._wall, is_stream=is_stream)
            elif is_stream:
                group.is_stream = True
            return group

    def stream(self, name: str, expected_hz: Rate = None,
               dropped: Callable[[], int] | None = None) -> StreamHealth:
        """The group of stream ``name`` (made on first use). ``expected_hz``: a rate or a
        callable (None: the input's rate); ``dropped``: a callable giving a count of lost
        messages kept elsewhere (a synchroniser's, a sequence tracker's)."""
        group = self._group(name, True)
        if expected_hz is not None:
            group.expected_hz = expected_hz
        if dropped is not None:
            group.dropped_source = dropped
        return group

    def stage(self, name: str, stream: str | None = None) -> AbstractContextManager[None]:
        """``with health.stage('depth', stream='depth/image_raw'):`` times one run; without
        ``stream`` the stage is a group of its own."""
        return self._group(stream or name, False).stage(name)

    def set_queue(self, name: str, depth: Count, stream: str | None = None) -> None:
        self._group(stream or name, False).set_queue(name, depth)

    def count_drop(self, stream: str, n: int = 1) -> None:
        self._group(stream, True).drop(n)

    def remove(self, name: str) -> None:
        """Forget a group (a stream no longer subscribed: it must not turn ERROR)."""
        with self._lock:
            self._groups.pop(name, None)

    @property
    def names(self) -> list[str]:
        with self._lock:
            return list(self._groups)

    def cpu_percent(self) -> float | None:
        """CPU time of the process over wall time since the previous call (% of one core)."""
        now, cpu = self._clock(), self._process()
        last_now, last_cpu = self._cpu_last
        self._cpu_last = (now, cpu)
        if now <= last_now:
            return None
        return 100.0 * (cpu - last_cpu) * 1e9 / (now - last_now)

    def report(self) -> HealthReport:
        with self._lock:
            groups = list(self._groups.values())
        return HealthReport(tuple(g.figures() for g in groups), self.cpu_percent(),
                            self.errors())


def cdr_header_stamp_ns(data: bytes) -> int | None:
    """The ``header.stamp`` of a serialized (CDR) message whose first field is a
    std_msgs/Header (Image, CameraInfo, PointCloud2, TransformStamped), without decoding it;
    None when ``data`` is too short or not CDR."""
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        return None
    order: Literal['little', 'big'] = 'little' if data[1] == 1 else 'big'
    sec = int.from_bytes(data[4:8], order, signed=True)
    nsec = int.from_bytes(data[8:12], order)
    return sec * 1_000_000_000 + nsec
