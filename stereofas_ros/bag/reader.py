"""Reading recorded bags (rosbag2 folder, .mcap or .db3): a summary, and the raw messages of a
replay streamed in time order with clear errors for damaged files."""

from __future__ import annotations

import os
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from rosbags.interfaces import Connection, QosDurability
from rosbags.rosbag2 import Reader

from stereofas_ros.bag.layout import check_bag
from stereofas_ros.bag.mcapverify import McapIndex, read_index, verified_messages
from stereofas_ros.errors import BagError


def read_bag_summary(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Summarise a rosbag2 folder (or a single .mcap/.db3 file).

    Returns ``{'path', 'message_count', 'start_ns', 'end_ns', 'duration_ns', 'topics':
    {topic: {'type', 'count'}}, 'custom_data': {str: str}}``; ``start_ns``/``end_ns`` are the
    first and last message timestamps (None for an empty bag).
    """
    p = check_bag(path).path
    try:
        with Reader(p) as reader:
            count = reader.message_count
            topics = {t: {'type': info.msgtype or '', 'count': info.msgcount}
                      for t, info in sorted(reader.topics.items())}
            start = reader.start_time if count else None
            end = reader.end_time - 1 if count else None
            custom = getattr(reader.storage.metadata, 'custom', None) or {}
    except Exception as exc:  # ReaderError, OSError, and parser errors of a corrupt file
        raise BagError(f'expected a readable rosbag2 at {p}, got: {exc}') from None
    return {
        'path': str(p),
        'message_count': int(count),
        'start_ns': start,
        'end_ns': end,
        'duration_ns': (end - start) if count and start is not None and end is not None else 0,
        'topics': topics,
        'custom_data': {str(k): str(v) for k, v in dict(custom).items()},
    }


@dataclass(frozen=True)
class BagTopic:
    """A topic in a bag: its type, message count, and whether it was latched (every offered
    QoS profile transient local) with the offered history ``depth`` (0: unknown)."""

    name: str
    msgtype: str
    count: int
    latched: bool = False
    depth: int = 0


def _latched(conns: Sequence[Connection]) -> tuple[bool, int]:
    profiles = [q for c in conns for q in getattr(c.ext, 'offered_qos_profiles', [])]
    latched = bool(profiles) and all(q.durability == QosDurability.TRANSIENT_LOCAL
                                     for q in profiles)
    depth = max((int(q.depth) for q in profiles), default=0)
    return latched, depth


class BagPlayback:
    """A recorded bag (rosbag2 folder, .mcap or .db3) opened to stream its raw messages.

    Opening checks the bag first and raises :class:`BagError` naming the file and the problem
    (truncated MCAP, missing metadata.yaml, not a bag ...). :meth:`messages` streams the
    serialized messages in time order without loading the bag (one MCAP chunk at a time);
    reader errors on a corrupt file come out as :class:`BagError` too. Every MCAP chunk's
    CRC is checked before its messages are handed out: a chunk that fails is skipped, and
    one line on it goes to :attr:`problems` and to ``on_problem`` (e.g. a node's logger).
    """

    def __init__(self, path: str | os.PathLike[str],
                 on_problem: Callable[[str], None] | None = None) -> None:
        self.layout = check_bag(path)
        self.problems: list[str] = []
        self.on_problem = on_problem
        self.path = self.layout.path
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - ReaderError, OSError, parser errors
            raise BagError(f'expected a readable rosbag2 at {self.path}, got: {exc}') \
                from None
        by_topic: dict[str, list[Connection]] = {}
        for c in self._reader.connections:
            by_topic.setdefault(c.topic, []).append(c)
        self._conns = by_topic
        self._indexes: list[McapIndex] | None = None
        if self.layout.storage == 'mcap':
            indexes = [read_index(f) for f in self.layout.files]
            if all(i is not None for i in indexes):
                self._indexes = [i for i in indexes if i is not None]
        self.topics: dict[str, BagTopic] = {}
        for name, conns in sorted(by_topic.items()):
            latched, depth = _latched(conns)
            self.topics[name] = BagTopic(name, conns[0].msgtype,
                                         sum(c.msgcount for c in conns), latched, depth)

    @property
    def message_count(self) -> int:
        return int(self._reader.message_count)

    @property
    def start_ns(self) -> int | None:
        """First message timestamp (None: empty bag)."""
        return int(self._reader.start_time) if self.message_count else None

    @property
    def end_ns(self) -> int | None:
        """Last message timestamp (None: empty bag)."""
        return int(self._reader.end_time) - 1 if self.message_count else None

    @property
    def custom_data(self) -> dict[str, str]:
        custom = getattr(self._reader.storage.metadata, 'custom', None) or {}
        return {str(k): str(v) for k, v in dict(custom).items()}

    def messages(self, topics: Collection[str] | None = None,
                 start_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, timestamp ns, serialized bytes) in time order; ``topics`` None: all."""
        names = list(self.topics) if topics is None else [t for t in topics]
        unknown = sorted(set(names) - set(self.topics))
        if unknown:
            raise BagError(f'expected topics of {self.path}, got unknown {unknown}')
        conns = [c for t in names for c in self._conns[t]]
        if not conns:
            return
        try:
            if self._indexes is not None:  # CRC-checked chunks, a bad one skipped
                yield from verified_messages(self._indexes, set(names), start_ns,
                                             self._problem)
                return
            for conn, ts, raw in self._reader.messages(conns, start=start_ns):
                yield conn.topic, int(ts), raw if isinstance(raw, bytes) else bytes(raw)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - a corrupt file shows up while reading
            where = self.layout.files[0] if len(self.layout.files) == 1 else self.path
            raise BagError(f'{where}: expected readable messages (the file is damaged), got:'
                           f' {type(exc).__name__}: {exc}') from None

    def _problem(self, text: str) -> None:
        if text in self.problems:  # the same chunk read again (another topic, a rewind)
            return
        self.problems.append(text)
        if self.on_problem is not None:
            self.on_problem(text)

    def close(self) -> None:
        if self._reader.is_open:
            self._reader.close()

    def __enter__(self) -> BagPlayback:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
