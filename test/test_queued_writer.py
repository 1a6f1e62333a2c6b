"""QueuedBagWriter: the bag written from its own thread, in order, nothing dropped."""

from __future__ import annotations

import threading
import time

import pytest

from stereofas_ros.bag import BagPlayback, BagWriter, QueuedBagWriter
from stereofas_ros.contract import IMAGE
from stereofas_ros.errors import StereofasError


class SlowBag:
    """A stand-in bag whose writes wait for a gate, and fail on one topic."""

    def __init__(self) -> None:
        self.topics: dict[str, str] = {}
        self.written: list[tuple[str, int, bytes]] = []
        self.gate = threading.Event()

    def add_topic(self, topic: str, msgtype: str, qos) -> None:
        self.topics[topic] = msgtype

    def write(self, topic: str, stamp: int, data: bytes) -> None:
        self.gate.wait(5.0)
        if topic == '/bad':
            raise OSError('No space left on device')
        self.written.append((topic, stamp, bytes(data)))


def test_messages_reach_a_real_bag_in_order(tmp_path):
    bag = BagWriter(tmp_path / 'bag', background=False)
    q = QueuedBagWriter(bag, on_error=lambda t, e: pytest.fail(f'{t}: {e}'))
    for i in range(50):
        q.put('/camera/a' if i % 2 else '/camera/b', IMAGE, bytes([i]) * (1000 + i), 10 + i)
    q.close()
    assert bag.stats['/camera/a'].count == 25 and bag.stats['/camera/b'].count == 25
    bag.close()
    with BagPlayback(tmp_path / 'bag') as play:
        got = [(ts, len(data)) for _, ts, data in play.messages()]
    assert got == [(10 + i, 1000 + i) for i in range(50)]


def test_put_waits_for_room_instead_of_dropping():
    bag = SlowBag()
    q = QueuedBagWriter(bag, on_error=lambda t, e: None, max_bytes=3000)
    done = threading.Event()

    def producer() -> None:
        for i in range(5):
            q.put('/t', IMAGE, bytes(1000), i)
        done.set()

    threading.Thread(target=producer, daemon=True).start()
    time.sleep(0.3)
    assert not done.is_set()  # 3000 bytes are waiting (and one message is being written)
    assert q.queued_bytes <= 3000
    bag.gate.set()
    assert done.wait(5.0)
    q.close()
    assert [s for _, s, _ in bag.written] == [0, 1, 2, 3, 4]
    assert q.queued_bytes == 0


def test_a_failed_write_is_reported_and_the_next_ones_are_written():
    bag = SlowBag()
    bag.gate.set()
    errors: list[tuple[str, str]] = []
    q = QueuedBagWriter(bag, on_error=lambda t, e: errors.append((t, str(e))))
    q.put('/ok', IMAGE, b'1', 1)
    q.put('/bad', IMAGE, b'2', 2)
    q.put('/ok', IMAGE, b'3', 3)
    q.close()
    assert errors == [('/bad', 'No space left on device')]
    assert [(t, s) for t, s, _ in bag.written] == [('/ok', 1), ('/ok', 3)]
    with pytest.raises(StereofasError, match='closed'):
        q.put('/ok', IMAGE, b'4', 4)


def test_a_bound_must_be_positive():
    with pytest.raises(StereofasError, match='max_bytes > 0'):
        QueuedBagWriter(SlowBag(), on_error=lambda t, e: None, max_bytes=0)
