"""What the summary section of a complete MCAP file says, read with the ``mcap`` library:
per-topic first/last log times (:func:`mcap_topic_times`, cheap: the index, not the data) and
the file's schemas, channels, counts and rosbag2 metadata record (:func:`mcap_file_scan`)."""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import IO, Any

import yaml
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import MessageIndex
from mcap.summary import Summary

from stereofas_ros.bag.mcaprecords import (
    FRAME,
    OP_MESSAGE_INDEX,
    ROSBAG2_METADATA_NAME,
    McapCorrupt,
    McapScan,
    channel_info,
    read_record,
    schema_info,
)
from stereofas_ros.errors import BagError

_READ_ERRORS = (OSError, McapError, McapCorrupt, struct.error, UnicodeDecodeError,
                ValueError, KeyError)


def _summary(reader: SeekingReader) -> Summary:
    summary = reader.get_summary()
    if summary is None:
        raise McapCorrupt('expected a summary section, got none')
    return summary


def _index_times(f: IO[bytes], offset: int) -> list[int]:
    """Log times in the message index record at ``offset`` (seeking the file by hand: the
    library reads message indexes only on its way through a whole chunk)."""
    f.seek(offset)
    head = f.read(FRAME.size)
    if len(head) != FRAME.size or head[0] != OP_MESSAGE_INDEX:
        raise McapCorrupt(f'expected a message index at {offset}')
    index = read_record(MessageIndex, f.read(FRAME.unpack(head)[1]))
    return [t for t, _ in index.records]


def mcap_topic_times(path: str | os.PathLike[str]) -> dict[str, tuple[int, int | None,
                                                                      int | None]]:
    """topic -> (count, first log time, last log time) from a complete MCAP's index.

    Reads only the summary and, per channel, the message indexes of the chunks that can hold
    its first and last message. Raises :class:`BagError` for a file without a usable index.
    """
    p = Path(path)
    try:
        with open(p, 'rb') as f:
            summary = _summary(SeekingReader(f))
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            chunks = [(c.message_start_time, c.message_end_time, c.message_index_offsets)
                      for c in summary.chunk_indexes]
            out: dict[str, tuple[int, int | None, int | None]] = {}
            for cid, ch in summary.channels.items():
                first: int | None = None
                last: int | None = None
                mine = [c for c in chunks if cid in c[2]]
                for start, _, offsets in sorted(mine, key=lambda c: c[0]):
                    if first is not None and start > first:
                        break
                    times = _index_times(f, offsets[cid])
                    if times:
                        first = min(times) if first is None else min(first, *times)
                for _, stop, offsets in sorted(mine, key=lambda c: -c[1]):
                    if last is not None and stop < last:
                        break
                    times = _index_times(f, offsets[cid])
                    if times:
                        last = max(times) if last is None else max(last, *times)
                n, f0, f1 = out.get(ch.topic, (0, None, None))
                out[ch.topic] = (
                    n + counts.get(cid, 0),
                    first if f0 is None else (f0 if first is None else min(f0, first)),
                    last if f1 is None else (f1 if last is None else max(f1, last)),
                )
            return out
    except _READ_ERRORS as exc:
        raise BagError(f'{p}: expected a readable MCAP index, got: {exc}') from None


def _rosbag2_metadata(reader: SeekingReader) -> dict[str, Any] | None:
    """The ``rosbag2`` metadata record (found through the summary's metadata index)."""
    try:
        for record in reader.iter_metadata():
            if record.name == ROSBAG2_METADATA_NAME:
                doc = yaml.safe_load(record.metadata.get('serialized_metadata', ''))
                return doc if isinstance(doc, dict) else None
    except (*_READ_ERRORS, yaml.YAMLError):
        return None
    return None


def mcap_file_scan(path: Path) -> McapScan:
    """Schemas, channels, per-channel counts, times and the rosbag2 metadata of a complete
    MCAP, from its summary. Raises :class:`McapCorrupt` when the summary does not read or has
    no statistics."""
    scan = McapScan(path, complete_data_section=True)
    try:
        with open(path, 'rb') as f:
            reader = SeekingReader(f)
            summary = _summary(reader)
            stats = summary.statistics
            if stats is None:
                raise McapCorrupt('expected MCAP statistics, got none')
            scan.schemas = {sid: schema_info(s) for sid, s in summary.schemas.items()}
            scan.channels = {cid: channel_info(c) for cid, c in summary.channels.items()}
            scan.channel_counts = {int(c): int(n)
                                   for c, n in stats.channel_message_counts.items()}
            if stats.message_count:
                scan.start_ns, scan.end_ns = stats.message_start_time, stats.message_end_time
            scan.rosbag2_metadata = _rosbag2_metadata(reader)
    except McapCorrupt:
        raise
    except _READ_ERRORS as exc:
        raise McapCorrupt(str(exc)) from None
    return scan
