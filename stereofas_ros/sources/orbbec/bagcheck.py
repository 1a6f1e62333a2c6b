"""A look at an Orbbec SDK recording (a ROS1 bag v2.0) before the SDK sees it.

The SDK's player crashes the whole process on BZ2-compressed chunks (a segfault, no Python
exception), so a file is walked here first, record by record: the magic line, the bag
header, every chunk (its compression must be ``none`` or ``lz4`` and its data must
decompress to the size its header gives), the index records, the connection and chunk-info
records after ``index_pos``. Anything else (missing, truncated, garbage, not indexed, BZ2)
is refused with one line saying what was found.

The layout (ROS1 bag format 2.0): after ``#ROSBAG V2.0\\n`` come records, each
``<uint32 header_len><header><uint32 data_len><data>``; a header is fields
``<uint32 len>name=value``; ``op`` (one byte) says which record: 0x03 bag header, 0x05
chunk, 0x04 index data, 0x07 connection, 0x06 chunk info.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import lz4.frame

from stereofas_ros.errors import DeviceError

MAGIC = b'#ROSBAG V2.0\n'
OP_BAG_HEADER, OP_CHUNK, OP_INDEX, OP_CONNECTION, OP_CHUNK_INFO = 0x03, 0x05, 0x04, 0x07, 0x06
PLAYABLE = ('none', 'lz4')


@dataclass(frozen=True)
class BagSummary:
    """What the walk found: chunk and connection counts, the chunk compressions."""

    chunks: int
    connections: int
    compressions: tuple[str, ...]


def _fields(header: bytes) -> dict[str, bytes]:
    fields: dict[str, bytes] = {}
    pos = 0
    while pos < len(header):
        if pos + 4 > len(header):
            raise ValueError('a header field runs past its header')
        (n,) = struct.unpack_from('<I', header, pos)
        field = header[pos + 4:pos + 4 + n]
        if len(field) != n or b'=' not in field:
            raise ValueError('a header field is cut or has no "="')
        name, value = field.split(b'=', 1)
        fields[name.decode('ascii', 'replace')] = value
        pos += 4 + n
    return fields


def _read_exact(f: BinaryIO, n: int, what: str) -> bytes:
    data = f.read(n)
    if len(data) != n:
        raise ValueError(f'the file ends inside {what} (truncated)')
    return data


def _record(f: BinaryIO, size: int, with_data: bool) -> tuple[dict[str, bytes], bytes, int]:
    """The next record's header fields, its data (or b'' if not read) and its data length."""
    (hlen,) = struct.unpack('<I', _read_exact(f, 4, 'a record header length'))
    if hlen > size:
        raise ValueError(f'a record header of {hlen} bytes in a file of {size}')
    fields = _fields(_read_exact(f, hlen, 'a record header'))
    (dlen,) = struct.unpack('<I', _read_exact(f, 4, 'a record data length'))
    if f.tell() + dlen > size:
        raise ValueError('the file ends inside a record (truncated)')
    if with_data:
        return fields, _read_exact(f, dlen, 'a record'), dlen
    f.seek(dlen, 1)
    return fields, b'', dlen


def _op(fields: dict[str, bytes]) -> int:
    op = fields.get('op')
    if op is None or len(op) != 1:
        raise ValueError('a record without its "op" field')
    return op[0]


def _check_chunk(fields: dict[str, bytes], data: bytes) -> str:
    comp = fields.get('compression', b'?').decode('ascii', 'replace')
    if comp not in PLAYABLE:
        raise DeviceError(
            f'expected chunks compressed with {" or ".join(PLAYABLE)}, got {comp!r} (the Orbbec'
            ' SDK crashes on BZ2 chunks; re-save the bag uncompressed or with LZ4)')
    (size,) = struct.unpack('<I', fields.get('size', b'\0\0\0\0')[:4].ljust(4, b'\0'))
    if comp == 'lz4':
        try:
            data = lz4.frame.decompress(data)
        except RuntimeError as exc:
            raise ValueError(f'an LZ4 chunk does not decompress ({exc})') from None
    if len(data) != size:
        raise ValueError(f'a chunk of {len(data)} bytes where its header says {size}')
    return comp


def check_bag(path: str | Path) -> BagSummary:
    """Walk the recording at ``path``; DeviceError with the reason unless the SDK can play it."""
    p = Path(path)
    try:
        size = p.stat().st_size
        with p.open('rb') as f:
            if f.read(len(MAGIC)) != MAGIC:
                raise ValueError(f'the file does not start with {MAGIC!r} (not a ROS1 bag v2.0)')
            fields, _, _ = _record(f, size, with_data=False)
            if _op(fields) != OP_BAG_HEADER:
                raise ValueError('the first record is not the bag header')
            (index_pos,) = struct.unpack('<Q', fields.get('index_pos', b'')[:8].ljust(8, b'\0'))
            (n_chunks,) = struct.unpack('<I', fields.get('chunk_count', b'')[:4].ljust(4, b'\0'))
            if index_pos == 0 or index_pos > size:
                raise ValueError(f'index_pos {index_pos} in a file of {size} bytes (not indexed'
                                 ' or truncated: the recording was not closed)')
            comps: list[str] = []
            while f.tell() < index_pos:
                fields, data, _ = _record(f, size, with_data=True)
                op = _op(fields)
                if op == OP_CHUNK:
                    comps.append(_check_chunk(fields, data))
                elif op != OP_INDEX:
                    raise ValueError(f'record op {op:#04x} among the chunks')
            if f.tell() != index_pos:
                raise ValueError('the last chunk runs past index_pos')
            conns = infos = 0
            while f.tell() < size:
                fields, _, _ = _record(f, size, with_data=False)
                op = _op(fields)
                if op not in (OP_CONNECTION, OP_CHUNK_INFO):
                    raise ValueError(f'record op {op:#04x} in the index')
                conns += op == OP_CONNECTION
                infos += op == OP_CHUNK_INFO
    except OSError as exc:
        raise DeviceError(f'expected a readable recording at {p}, got {exc}') from None
    except ValueError as exc:
        raise DeviceError(f'expected an intact Orbbec recording at {p}, got: {exc}') from None
    if len(comps) != n_chunks or infos != n_chunks:
        raise DeviceError(f'expected an intact Orbbec recording at {p}, got {len(comps)} chunks'
                          f' and {infos} chunk infos where the header says {n_chunks}')
    return BagSummary(len(comps), conns, tuple(sorted(set(comps))))
