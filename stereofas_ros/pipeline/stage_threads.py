"""Pipelined stages: each stage runs in its own thread and hands its result to the next
through a bounded queue, so that capture, depth, alignment and publishing of consecutive
frames overlap (OpenCV and numpy release the GIL in their heavy calls).

A full queue drops its oldest item (a frame that would only come out later than a newer one)
and counts it: a slow stage costs frames, never an unbounded backlog or latency.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

Stage = Callable[[Any], Any]  # item -> item for the next stage (None: nothing to pass on)


@dataclass
class StageStats:
    """What one stage did: items done, dropped at its input, failed, and its busy time."""

    done: int = 0
    dropped: int = 0
    failed: int = 0
    busy_s: float = 0.0
    last_s: float = 0.0
    times_s: collections.deque[float] = field(
        default_factory=lambda: collections.deque(maxlen=300))


class StageThreads:
    """``stages``: (name, function) in order; ``submit(item)`` feeds the first. A stage's
    exception is counted and passed to ``on_error(name, exc)``; the item is dropped and the
    thread goes on."""

    def __init__(self, stages: Sequence[tuple[str, Stage]], queue_size: int = 2,
                 on_error: Callable[[str, BaseException], None] | None = None) -> None:
        if queue_size < 1:
            raise ValueError(f'expected queue_size >= 1, got {queue_size}')
        self.names = [n for n, _ in stages]
        self.stats = {n: StageStats() for n in self.names}
        self._queues: list[collections.deque[Any]] = [collections.deque() for _ in stages]
        self._size = queue_size
        self._cond = threading.Condition()
        self._stop = False
        self._busy = [False] * len(stages)
        self._on_error = on_error
        self._threads = [threading.Thread(target=self._run, args=(i, fn), daemon=True,
                                          name=f'stage-{name}')
                         for i, (name, fn) in enumerate(stages)]
        for th in self._threads:
            th.start()

    def submit(self, item: Any) -> None:
        """Feed the first stage (never blocks)."""
        self._put(0, item)

    def _put(self, i: int, item: Any) -> None:
        with self._cond:
            q = self._queues[i]
            if len(q) >= self._size:
                q.popleft()
                self.stats[self.names[i]].dropped += 1
            q.append(item)
            self._cond.notify_all()

    def depths(self) -> dict[str, int]:
        """Items waiting at each stage's input."""
        with self._cond:
            return {n: len(q) for n, q in zip(self.names, self._queues, strict=True)}

    def _run(self, i: int, fn: Stage) -> None:
        name = self.names[i]
        stats = self.stats[name]
        while True:
            with self._cond:
                while not self._queues[i] and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                item = self._queues[i].popleft()
                self._busy[i] = True
            t0 = time.perf_counter()
            try:
                out = fn(item)
            except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the stage
                out = None
                stats.failed += 1
                if self._on_error is not None:
                    self._on_error(name, exc)
            dt = time.perf_counter() - t0
            stats.done += 1
            stats.busy_s += dt
            stats.last_s = dt
            stats.times_s.append(dt)
            if out is not None and i + 1 < len(self._queues):
                self._put(i + 1, out)
            with self._cond:
                self._busy[i] = False
                self._cond.notify_all()

    def idle(self) -> bool:
        with self._cond:
            return not any(self._queues) and not any(self._busy)

    def wait_idle(self, timeout: float) -> bool:
        """Wait until every queue is empty and no stage is working (True) or ``timeout``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while any(self._queues) or any(self._busy):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def close(self, timeout: float = 5.0) -> None:
        """Finish what is queued (up to ``timeout``), then stop the threads."""
        self.wait_idle(timeout)
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        for th in self._threads:
            th.join(timeout)
