"""rosbag2 SQLite (.db3) bags: per-topic counts and times, and what a metadata.yaml rebuild
needs from the database."""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.bag.metadata_yaml import FileStats, old_topics, topic_entry
from stereofas_ros.errors import BagError


def sqlite_topic_times(path: str | os.PathLike[str]) -> dict[str, tuple[int, int | None,
                                                                        int | None]]:
    """topic -> (count, first, last) timestamps from a rosbag2 .db3 (read only)."""
    p = Path(path)
    try:
        con = sqlite3.connect(f'{p.resolve().as_uri()}?immutable=1', uri=True)
        try:
            rows = con.execute(
                'SELECT topics.name, COUNT(messages.id), MIN(messages.timestamp),'
                ' MAX(messages.timestamp) FROM topics LEFT JOIN messages'
                ' ON topics.id = messages.topic_id GROUP BY topics.id').fetchall()
        finally:
            con.close()
    except sqlite3.Error as exc:
        raise BagError(f'{p}: expected a rosbag2 SQLite database, got: {exc}') from None
    out: dict[str, tuple[int, int | None, int | None]] = {}
    for name, n, first, last in rows:
        c0, f0, l0 = out.get(name, (0, None, None))
        out[name] = (c0 + int(n), first if f0 is None else min(f0, first or f0),
                     last if l0 is None else max(l0, last or l0))
    return out


def sqlite_scan(path: Path, old: Mapping[str, Any] | None,
                 version: int) -> tuple[list[dict[str, Any]], FileStats]:
    """Topics (``topics_with_message_count`` items, keeping the topic metadata of ``old``
    for an unchanged topic) and counts of a rosbag2 .db3. Opened read-write so that SQLite
    itself can roll back a transaction a crash left half-done (its journal); nothing else is
    changed."""
    try:
        con = sqlite3.connect(f'{path.resolve().as_uri()}?mode=rw', uri=True)
    except sqlite3.Error as exc:
        raise BagError(f'{path}: expected a rosbag2 SQLite database, got: {exc}') from None
    try:
        cols = {r[1] for r in con.execute('PRAGMA table_info(topics)')}
        if not {'id', 'name', 'type', 'serialization_format'} <= cols:
            raise BagError(f'{path}: expected a rosbag2 topics table, got columns'
                           f' {sorted(cols)}')
        qos_col = 'offered_qos_profiles' if 'offered_qos_profiles' in cols else "''"
        hash_col = 'type_description_hash' if 'type_description_hash' in cols else "''"
        rows = con.execute(
            f'SELECT topics.name, topics.type, topics.serialization_format, {qos_col},'
            f' {hash_col}, COUNT(messages.id) FROM topics LEFT JOIN messages'
            ' ON topics.id = messages.topic_id GROUP BY topics.id ORDER BY topics.id'
        ).fetchall()
        first, last, total = con.execute(
            'SELECT MIN(timestamp), MAX(timestamp), COUNT(*) FROM messages').fetchone()
    except sqlite3.Error as exc:
        raise BagError(f'{path}: expected a readable rosbag2 SQLite database, got: {exc}') \
            from None
    finally:
        con.close()
    previous = old_topics(old)
    topics = []
    for name, msgtype, fmt, qos, digest, n in rows:
        prev = previous.get(name)
        if prev is not None and prev.get('type') == msgtype:
            topics.append({'topic_metadata': dict(prev), 'message_count': int(n)})
            continue
        qos_value: Any = qos or ''
        if version >= 9:
            try:
                qos_value = yaml.safe_load(qos) if qos else []
            except yaml.YAMLError:
                qos_value = []
        topics.append(topic_entry(name, msgtype, int(n), serialization_format=fmt,
                                  offered_qos_profiles=qos_value,
                                  type_description_hash=digest or ''))
    return topics, FileStats(path.name, int(total), first, last)
