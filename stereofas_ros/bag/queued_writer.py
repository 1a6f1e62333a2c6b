"""Writing a bag from its own thread, so that the threads that produce the messages never wait
for the file.

A :class:`BagWriter` closes a chunk (megabytes written to the file) inside whichever
``write`` call fills it, under its lock: a pipeline stage that also records would stall for
that write, and the next stage's publishing behind it. :class:`QueuedBagWriter` takes the
messages into a queue and writes them from one thread, in the order given. Nothing is
dropped: when ``max_bytes`` are waiting, :meth:`put` waits (back-pressure) rather than lose a
message. :meth:`close` returns when everything given so far is written and ends the thread
(the bag itself stays open: its owner finishes it). A failed write is
handed to ``on_error`` and the thread goes on with the next message.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from stereofas_ros.bag.writer import BagWriter
from stereofas_ros.errors import StereofasError

MAX_QUEUED_BYTES = 256 << 20
"""Default bound of the bytes waiting to be written (8 s of the default streams at 30 fps)."""

ErrorHandler = Callable[[str, BaseException], None]


class QueuedBagWriter:
    """A writer thread in front of a :class:`BagWriter` (see the module docstring)."""

    def __init__(self, bag: BagWriter, on_error: ErrorHandler,
                 max_bytes: int = MAX_QUEUED_BYTES) -> None:
        if max_bytes <= 0:
            raise StereofasError(f'expected max_bytes > 0, got {max_bytes}')
        self.bag = bag
        self._on_error = on_error
        self._max = max_bytes
        self._queue: deque[tuple[str, str, Sequence[Any], int, Any]] = deque()
        self._queued = 0  # bytes waiting, the message being written included
        self._closing = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, name='bag-writer', daemon=True)
        self._thread.start()

    @property
    def queued_bytes(self) -> int:
        return self._queued

    def put(self, topic: str, msgtype: str, data: bytes | bytearray | memoryview,
            timestamp_ns: int, qos_profiles: Sequence[Any] = ()) -> None:
        """Queue one serialized message (the topic is added to the bag on its first message,
        with ``msgtype`` and ``qos_profiles``). Waits while ``max_bytes`` are queued."""
        n = len(data)
        with self._cond:
            if self._closing:
                raise StereofasError(f'expected an open bag writer, got a closed one ({topic})')
            while self._queued and self._queued + n > self._max:
                self._cond.wait()
            self._queue.append((topic, msgtype, qos_profiles, timestamp_ns, data))
            self._queued += n
            self._cond.notify_all()

    def close(self) -> None:
        """Write what is queued and end the writer thread; later :meth:`put` calls raise."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return  # closing, and everything is written
                topic, msgtype, qos, stamp, data = self._queue.popleft()
            try:
                if topic not in self.bag.topics:
                    self.bag.add_topic(topic, msgtype, qos)
                self.bag.write(topic, stamp, data)
            except Exception as exc:  # noqa: BLE001 - reported, the next message is written
                self._on_error(topic, exc)
            finally:
                with self._cond:
                    self._queued -= len(data)
                    self._cond.notify_all()
