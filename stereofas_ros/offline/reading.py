"""A recorded session's bag opened for offline work, and its frames in stamp order."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from stereofas_ros.bag import BagPlayback
from stereofas_ros.contract import (
    ALIGNED_TOPICS,
    DEPTH_TOPICS,
    FRAME_TOPICS,
    RAW_TOPICS,
)
from stereofas_ros.errors import BagError
from stereofas_ros.offline.frames import Frame, FrameGrouper
from stereofas_ros.offline.topics import camera_topics
from stereofas_ros.session import SessionInfo, session_of


@dataclass
class OpenedBag:
    """A bag opened for offline work: its camera topics and session."""

    bag: BagPlayback
    topics: dict[str, str]  # relative -> the bag's topic
    session: SessionInfo

    @property
    def path(self) -> Path:
        return self.bag.path

    def frame_topics(self, include_derived: bool) -> list[str]:
        """The relative frame topics that have messages."""
        rels = RAW_TOPICS + (DEPTH_TOPICS + ALIGNED_TOPICS if include_derived else ())
        return [r for r in rels if r in self.topics and self.bag.topics[self.topics[r]].count]

    def expected_frames(self) -> int:
        counts = [self.bag.topics[self.topics[r]].count for r in FRAME_TOPICS
                  if r in self.topics and r.endswith('image_raw')]
        return max(counts, default=0)

    def close(self) -> None:
        self.bag.close()


def open_bag(path: str | os.PathLike[str], namespace: str | None = None) -> OpenedBag:
    """Open a recorded session's bag (:class:`BagError` naming the file and the problem)."""
    bag = BagPlayback(path)
    try:
        topics = camera_topics({t: i.msgtype for t, i in bag.topics.items()}, namespace)
        if not any(r in topics for r in FRAME_TOPICS if r.endswith('image_raw')):
            raise BagError(f'{bag.path}: expected stereofas image topics (rgb/, ir/, speckle/,'
                           f' depth/ image_raw), got {sorted(bag.topics) or "no topics"}')
        return OpenedBag(bag, topics, session_of(bag))
    except BaseException:
        bag.close()
        raise


def iter_frames(opened: OpenedBag, include_derived: bool = True) -> Iterator[Frame]:
    """The bag's frames in stamp order (messages of the frame topics only)."""
    rels = opened.frame_topics(include_derived)
    by_name = {opened.topics[r]: r for r in rels}
    grouper = FrameGrouper(rels)
    for name, log_ns, raw in opened.bag.messages(list(by_name)):
        yield from push_message(grouper, by_name[name], log_ns, raw, opened.path)
    yield from grouper.flush()


def push_message(grouper: FrameGrouper, rel: str, log_ns: int, raw: bytes, path: Path
                 ) -> list[Frame]:
    """``grouper.push``, a BagError naming the file and the topic."""
    try:
        return grouper.push(rel, log_ns, raw)
    except BagError as exc:
        raise BagError(f'{path}: {rel}: {exc}') from None
