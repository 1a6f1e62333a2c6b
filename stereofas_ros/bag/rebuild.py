"""Rebuild a damaged MCAP file (no footer, cut-off records) into a complete, indexed one.

:func:`rebuild_mcap` walks the data section record by record (header, schemas, channels,
chunks, messages, metadata, attachments); a truncated last record is dropped, the complete
records of a truncated uncompressed chunk are kept. Message records are copied byte for byte;
chunks are copied as they are (only their index is rebuilt) unless a chunk has to be cut, and
loose or salvaged records are regrouped into new chunks. Then come the ``rosbag2`` metadata
record, DataEnd, a new summary section and the footer. The records are read and written with
the ``mcap`` library (see :mod:`~stereofas_ros.bag.mcaprecords` for the framing kept here).
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import BinaryIO

import yaml
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Statistics,
    SummaryOffset,
)

from stereofas_ros.bag.mcaprecords import (
    FRAME,
    MCAP_MAGIC,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    ROSBAG2_METADATA_NAME,
    SUMMARY_OPS,
    McapCorrupt,
    McapScan,
    chunk_data,
    parse_channel,
    parse_message_head,
    parse_schema,
    read_chunk,
    read_record,
    record_bytes,
    split_records,
)
from stereofas_ros.contract import FILE_MODE
from stereofas_ros.errors import BagError

CHUNK_TARGET_BYTES = 1 << 20  # loose and salvaged records are regrouped into chunks this big


class _McapRebuilder:
    """Stream the complete records of a damaged MCAP into a new, indexed one."""

    def __init__(self, src: Path, out: BinaryIO) -> None:
        self.scan = McapScan(src)
        self.out = out
        self.pos = 0
        self.schema_bodies: dict[int, bytes] = {}
        self.channel_bodies: dict[int, bytes] = {}
        self.chunk_indexes: list[ChunkIndex] = []
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.loose = io.BytesIO()
        self.loose_index: dict[int, list[tuple[int, int]]] = {}
        self.loose_times: list[int] = []
        self.summary_definitions: list[tuple[int, bytes]] = []

    # -- output --------------------------------------------------------------------------

    def _write(self, data: bytes) -> int:
        start = self.pos
        self.out.write(data)
        self.pos += len(data)
        return start

    def _emit_chunk(self, start: int, end: int, usize: int, crc: int, compression: str,
                    compressed: bytes | memoryview,
                    index: Mapping[int, list[tuple[int, int]]]) -> None:
        data = bytes(compressed)
        chunk_start = self._write(record_bytes(Chunk(
            compression=compression, data=data, message_end_time=end,
            message_start_time=start, uncompressed_crc=crc, uncompressed_size=usize)))
        chunk_end = self.pos
        offsets = {cid: self._write(record_bytes(MessageIndex(cid, sorted(index[cid]))))
                   for cid in sorted(index)}
        self.chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start,
            chunk_length=chunk_end - chunk_start, message_index_offsets=offsets,
            message_index_length=self.pos - chunk_end, compression=compression,
            compressed_size=len(data), uncompressed_size=usize))
        self.scan.chunks_written += 1

    def _flush_loose(self) -> None:
        if not self.loose.tell():
            return
        data = self.loose.getvalue()
        times = self.loose_times
        self._emit_chunk(min(times) if times else 0, max(times) if times else 0, len(data),
                         zlib.crc32(data), '', data, self.loose_index)
        self.loose = io.BytesIO()
        self.loose_index = {}
        self.loose_times = []

    # -- records -------------------------------------------------------------------------

    def _count(self, cid: int, log_time: int) -> None:
        s = self.scan
        s.channel_counts[cid] = s.channel_counts.get(cid, 0) + 1
        s.start_ns = log_time if s.start_ns is None else min(s.start_ns, log_time)
        s.end_ns = log_time if s.end_ns is None else max(s.end_ns, log_time)

    def _register(self, op: int, body: memoryview) -> tuple[int, int] | None:
        """Check one schema/channel/message record (others pass). Returns (channel, log
        time) for a message; raises McapCorrupt for a record that must be dropped."""
        if op == OP_SCHEMA:
            schema = parse_schema(body)
            self.scan.schemas.setdefault(schema.id, schema)
            self.schema_bodies.setdefault(schema.id, bytes(body))
        elif op == OP_CHANNEL:
            ch = parse_channel(body)
            if ch.schema_id and ch.schema_id not in self.scan.schemas:
                raise McapCorrupt(f'channel {ch.id} ({ch.topic}) refers to unknown schema'
                                  f' {ch.schema_id}')
            self.scan.channels.setdefault(ch.id, ch)
            self.channel_bodies.setdefault(ch.id, bytes(body))
        elif op == OP_MESSAGE:
            cid, log_time = parse_message_head(body)
            if cid not in self.scan.channels:
                raise McapCorrupt(f'message on unknown channel {cid}')
            return cid, log_time
        return None

    def _add_loose(self, op: int, raw: memoryview, body: memoryview) -> bool:
        """Queue one top-level or salvaged record for a regrouped chunk; False if dropped."""
        try:
            msg = self._register(op, body)
        except McapCorrupt:
            if op == OP_MESSAGE:
                self.scan.dropped_messages += 1
            return False
        if op not in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            return True  # other records inside chunks carry nothing readers need
        if msg is not None:
            cid, log_time = msg
            self.loose_index.setdefault(cid, []).append((log_time, self.loose.tell()))
            self.loose_times.append(log_time)
            self._count(cid, log_time)
        self.loose.write(bytes(raw))
        if self.loose.tell() >= CHUNK_TARGET_BYTES:
            self._flush_loose()
        return True

    def _chunk(self, body: memoryview, truncated: bool, offset: int) -> None:
        try:
            chunk, cut = read_chunk(body, strict=False)
        except McapCorrupt:
            self.scan.notes.append(f'chunk at offset {offset}: header cut off, dropped')
            return
        compression = chunk.compression
        compressed = chunk.data
        if truncated:
            if compression:
                self.scan.notes.append(
                    f'chunk at offset {offset}: {compression} data cut off, dropped')
                return
            data = memoryview(compressed)
        else:
            if cut:
                self.scan.notes.append(f'chunk at offset {offset}: length mismatch, dropped')
                return
            try:
                raw = chunk_data(chunk)
            except McapCorrupt as exc:
                self.scan.notes.append(f'chunk at offset {offset}: {exc}; dropped')
                self._definitions_from_summary()
                return
            data = memoryview(raw)
        records, stop = split_records(data)
        clean = not truncated and stop == len(data)
        if clean:
            # Copy the chunk as it is if every record in it checks out.
            saved = (dict(self.scan.schemas), dict(self.scan.channels),
                     dict(self.schema_bodies), dict(self.channel_bodies))
            index: dict[int, list[tuple[int, int]]] = {}
            msgs: list[tuple[int, int]] = []
            try:
                for op, start, body_start, end in records:
                    msg = self._register(op, data[body_start:end])
                    if msg is not None:
                        index.setdefault(msg[0], []).append((msg[1], start))
                        msgs.append(msg)
            except McapCorrupt:
                clean = False
                (self.scan.schemas, self.scan.channels, self.schema_bodies,
                 self.channel_bodies) = saved
            if clean:
                self._flush_loose()
                for cid, t in msgs:
                    self._count(cid, t)
                times = [t for _, t in msgs]
                self._emit_chunk(min(times) if times else 0, max(times) if times else 0,
                                 chunk.uncompressed_size, chunk.uncompressed_crc, compression,
                                 compressed, index)
                self.scan.chunks_copied += 1
                return
        kept = 0
        for op, start, body_start, end in records:
            if self._add_loose(op, data[start:end], data[body_start:end]) and op == OP_MESSAGE:
                kept += 1
        self.scan.salvaged_messages += kept
        what = 'cut off' if truncated or stop != len(data) else 'with bad records'
        self.scan.notes.append(f'chunk at offset {offset} {what}: kept its {kept} complete'
                               ' messages')

    def _definitions_from_summary(self) -> None:
        """After a dropped chunk (it may have held the schemas and channels: rosbags writes
        them into the first chunk), the schema and channel records of the file's own summary,
        where it has a readable one, so that the messages of later chunks keep their
        channels. Identical repeats of these records are allowed by the format."""
        defs, self.summary_definitions = self.summary_definitions, []
        for op, raw in defs:
            self._add_loose(op, memoryview(raw), memoryview(raw)[FRAME.size:])
        if defs:
            self.scan.notes.append(f'{len(defs)} schema and channel records taken from the'
                                   ' summary')

    def run(self, f: BinaryIO, size: int) -> None:
        """Walk the data section of ``f`` (``size`` bytes) and copy what is complete."""
        s = self.scan
        self.summary_definitions = summary_definitions(f)
        f.seek(0)
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise McapCorrupt('is not an MCAP file (bad magic at the start)')
        head = f.read(FRAME.size)
        if len(head) != FRAME.size or head[0] != OP_HEADER:
            raise McapCorrupt('has no MCAP header record')
        hlen = FRAME.unpack(head)[1]
        if hlen > size - len(MCAP_MAGIC) - FRAME.size:
            raise McapCorrupt('has a cut-off MCAP header record')
        header = read_record(Header, f.read(hlen))
        s.profile = header.profile
        self._write(MCAP_MAGIC)
        self._write(record_bytes(Header(profile=header.profile, library=header.library)))
        pos = len(MCAP_MAGIC) + FRAME.size + hlen
        while True:
            if pos + FRAME.size > size:
                if pos < size:
                    s.dropped_bytes += size - pos
                    s.notes.append(f'{size - pos} bytes of a cut-off record at offset {pos}'
                                   ' dropped')
                break
            f.seek(pos)
            head = f.read(FRAME.size)
            op, length = FRAME.unpack(head)
            body_start = pos + FRAME.size
            if op in (OP_DATA_END, OP_FOOTER):
                s.complete_data_section = op == OP_DATA_END
                break
            if op == OP_HEADER or op == 0 or 0x10 <= op < 0x80:
                s.dropped_bytes += size - pos
                s.notes.append(f'invalid record (opcode 0x{op:02x}) at offset {pos}: the'
                               f' {size - pos} bytes from there on were not recovered')
                break
            if length > size - body_start:
                avail = size - body_start
                if op == OP_CHUNK:
                    self._chunk(memoryview(f.read(avail)), True, pos)
                else:
                    s.notes.append(f'record (opcode 0x{op:02x}) at offset {pos} cut off,'
                                   ' dropped')
                s.dropped_bytes += size - pos
                break
            if op in SUMMARY_OPS:
                pos = body_start + length
                continue
            body = memoryview(f.read(length))
            raw = memoryview(head + bytes(body)) if op != OP_CHUNK else body
            if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                if not self._add_loose(op, raw, body):
                    s.notes.append(f'record (opcode 0x{op:02x}) at offset {pos} invalid,'
                                   ' dropped')
            elif op == OP_CHUNK:
                self._chunk(body, False, pos)
            elif op == OP_METADATA:
                self._metadata(raw, body, pos)
            elif op == OP_ATTACHMENT:
                self._attachment(raw, body, pos)
            else:  # a custom record (0x80-0xff): keep it where it was
                self._flush_loose()
                self._write(bytes(raw))
            pos = body_start + length
        self._flush_loose()

    def _metadata(self, raw: memoryview, body: memoryview, pos: int) -> None:
        try:
            record = read_record(Metadata, body)
        except McapCorrupt:
            self.scan.notes.append(f'metadata record at offset {pos} invalid, dropped')
            return
        if record.name == ROSBAG2_METADATA_NAME:  # rebuilt at the end
            try:
                doc = yaml.safe_load(record.metadata.get('serialized_metadata', ''))
                if isinstance(doc, dict):
                    self.scan.rosbag2_metadata = doc
            except yaml.YAMLError:
                pass
            return
        self._flush_loose()
        start = self._write(bytes(raw))
        self.metadata_indexes.append(MetadataIndex(offset=start, length=len(raw),
                                                   name=record.name))

    def _attachment(self, raw: memoryview, body: memoryview, pos: int) -> None:
        try:
            record = read_record(Attachment, body)
        except McapCorrupt:
            self.scan.notes.append(f'attachment at offset {pos} invalid, dropped')
            return
        self._flush_loose()
        start = self._write(bytes(raw))
        self.attachment_indexes.append(AttachmentIndex(
            offset=start, length=len(raw), log_time=record.log_time,
            create_time=record.create_time, data_size=len(record.data), name=record.name,
            media_type=record.media_type))

    def finish(self, serialized_metadata: str | None) -> None:
        """Write the rosbag2 metadata record, DataEnd, the summary section and the footer."""
        if serialized_metadata is not None:
            rec = record_bytes(Metadata(name=ROSBAG2_METADATA_NAME,
                                        metadata={'serialized_metadata': serialized_metadata}))
            start = self._write(rec)
            self.metadata_indexes.append(MetadataIndex(offset=start, length=len(rec),
                                                       name=ROSBAG2_METADATA_NAME))
        self._write(record_bytes(DataEnd(data_section_crc=0)))
        summary_start = self.pos
        buf = io.BytesIO()
        groups = []

        def group(op: int, records: Iterable[McapRecord | bytes]) -> None:
            start = buf.tell()
            for r in records:
                buf.write(r if isinstance(r, bytes) else record_bytes(r))
            if buf.tell() > start:
                groups.append((op, summary_start + start, buf.tell() - start))

        def framed(op: int, bodies: Iterable[bytes]) -> list[bytes]:
            # Schemas and channels are copied as they were read (byte for byte).
            return [FRAME.pack(op, len(b)) + b for b in bodies]

        s = self.scan
        group(OP_SCHEMA, framed(OP_SCHEMA, [self.schema_bodies[k]
                                            for k in sorted(self.schema_bodies)]))
        group(OP_CHANNEL, framed(OP_CHANNEL, [self.channel_bodies[k]
                                              for k in sorted(self.channel_bodies)]))
        group(OP_CHUNK_INDEX, self.chunk_indexes)
        group(OP_ATTACHMENT_INDEX, self.attachment_indexes)
        group(OP_METADATA_INDEX, self.metadata_indexes)
        group(OP_STATISTICS, [Statistics(
            attachment_count=len(self.attachment_indexes),
            channel_count=len(self.channel_bodies),
            channel_message_counts=dict(sorted(s.channel_counts.items())),
            chunk_count=s.chunks_written, message_count=s.message_count,
            message_end_time=s.end_ns or 0, message_start_time=s.start_ns or 0,
            metadata_count=len(self.metadata_indexes), schema_count=len(self.schema_bodies))])
        offsets_start = summary_start + buf.tell()
        for op, start, length in groups:
            buf.write(record_bytes(SummaryOffset(group_opcode=op, group_start=start,
                                                 group_length=length)))
        footer = record_bytes(Footer(summary_start=summary_start,
                                     summary_offset_start=offsets_start, summary_crc=0))
        crc = zlib.crc32(buf.getvalue() + footer[:-4])  # the CRC covers all but itself
        footer = record_bytes(Footer(summary_start=summary_start,
                                     summary_offset_start=offsets_start, summary_crc=crc))
        self._write(buf.getvalue() + footer + MCAP_MAGIC)


def summary_definitions(f: BinaryIO) -> list[tuple[int, bytes]]:
    """The schema and channel records of a file's summary, framed (none: no readable
    summary, e.g. a file cut off by a crash)."""
    try:
        size = os.fstat(f.fileno()).st_size  # no record longer than the file is allocated
        summary = SeekingReader(f, record_size_limit=size).get_summary()
    except Exception:  # noqa: BLE001 - the mcap library raises several types on a bad tail
        return []
    if summary is None:
        return []
    return [(OP_SCHEMA, record_bytes(x)) for x in summary.schemas.values()] + [
        (OP_CHANNEL, record_bytes(x)) for x in summary.channels.values()]


def rebuild_mcap(src: str | os.PathLike[str], dst: str | os.PathLike[str],
                 serialized_metadata: Callable[[McapScan], str | None] | None = None
                 ) -> McapScan:
    """Write the complete records of MCAP ``src`` into a new, complete MCAP ``dst``.

    ``serialized_metadata(scan)`` gives the text of the ``rosbag2`` metadata record (None: no
    record). ``dst`` is created with mode 0600 and must not exist. Raises :class:`BagError`
    when ``src`` is not an MCAP file at all.
    """
    src, dst = Path(src), Path(dst)
    try:
        size = src.stat().st_size
        fd = os.open(dst, os.O_WRONLY | os.O_CREAT | os.O_EXCL, FILE_MODE)
    except OSError as exc:
        raise BagError(f'expected to read {src} and create {dst}, got: {exc}') from None
    ok = False
    try:
        with open(src, 'rb') as f, os.fdopen(fd, 'wb') as out:
            rb = _McapRebuilder(src, out)
            try:
                rb.run(f, size)
            except (McapCorrupt, struct.error) as exc:
                raise BagError(f'{src} {exc}') from None
            rb.finish(serialized_metadata(rb.scan) if serialized_metadata else None)
            out.flush()
            os.fsync(out.fileno())
        ok = True
    except OSError as exc:
        raise BagError(f'expected to rebuild {src} into {dst}, got: {exc}') from None
    finally:
        if not ok and dst.exists():
            dst.unlink()  # our own partial output, never the source
    return rb.scan
