"""Where a bag's pieces are and whether readers can open them: :func:`find_bag` resolves a
rosbag2 folder or a single .mcap/.db3 file, :func:`check_bag` raises a :class:`BagError`
naming the file and the problem for anything a reader would choke on (with ``stereofas bag
repair`` where a repair helps), and the advisory lock that marks a file being recorded."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

from mcap.records import Footer

from stereofas_ros.bag.mcaprecords import (
    FOOTER_BODY_LEN,
    FOOTER_LEN,
    FRAME,
    MCAP_MAGIC,
    OP_FOOTER,
    McapCorrupt,
    read_record,
)
from stereofas_ros.bag.metadata_yaml import (
    METADATA_YAML,
    STORAGE_SUFFIX,
    read_metadata_yaml,
)
from stereofas_ros.errors import BagError

SQLITE_MAGIC = b'SQLite format 3\x00'
REPAIR_HINT = 'run `stereofas bag repair {}` to rebuild it'
"""The hint an error about a repairable bag ends with (``.format(bag path)``)."""


@dataclass(frozen=True)
class BagLayout:
    """Where a bag's pieces are. ``folder`` is None for a bare .mcap/.db3 file; ``metadata``
    is the parsed ``rosbag2_bagfile_information`` mapping (None when missing or unreadable,
    ``metadata_problem`` then says why)."""

    path: Path
    folder: Path | None
    storage: str
    files: tuple[Path, ...]
    metadata: dict[str, Any] | None
    metadata_problem: str | None

    @property
    def metadata_path(self) -> Path | None:
        return None if self.folder is None else self.folder / METADATA_YAML


def find_bag(path: str | os.PathLike[str]) -> BagLayout:
    """Resolve a rosbag2 folder or a single .mcap/.db3 file into its pieces.

    Raises :class:`BagError` when the path does not exist or holds no storage file.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'expected a bag at {p}, got no such file or folder')
    if p.is_file():
        storage = {v: k for k, v in STORAGE_SUFFIX.items()}.get(p.suffix)
        if storage is None:
            raise BagError(f'expected a rosbag2 folder, .mcap or .db3 file, got {p}')
        return BagLayout(p, None, storage, (p,), None, None)
    if not p.is_dir():
        raise BagError(f'expected a rosbag2 folder, .mcap or .db3 file, got {p}')
    meta, problem = read_metadata_yaml(p)
    if meta is not None:
        files = tuple(p / PurePath(f).name for f in meta['relative_file_paths'])
        storage = str(meta['storage_identifier'])
        if not files:
            files = tuple(sorted(p.glob(f'*{STORAGE_SUFFIX[storage]}')))
        return BagLayout(p, p, storage, files, meta, None)
    found = {s: sorted(f for f in p.glob(f'*{suffix}') if f.is_file())
             for s, suffix in STORAGE_SUFFIX.items()}
    if found['mcap'] and found['sqlite3']:
        raise BagError(f'expected one storage format in {p}, got both .mcap and .db3 files'
                       f' and {METADATA_YAML} {problem}')
    storage = 'mcap' if found['mcap'] or not found['sqlite3'] else 'sqlite3'
    if not found[storage]:
        raise BagError(f'expected a rosbag2 folder ({METADATA_YAML} and .mcap or .db3 files)'
                       f' at {p}, got neither')
    return BagLayout(p, p, storage, tuple(found[storage]), None, problem)


def lock_for_writing(fd: int | None) -> None:
    """Mark an open file as being recorded: an exclusive advisory lock (flock) that the
    kernel drops when the writer closes it or dies, even by SIGKILL. No-op where flock is
    not available."""
    if fd is None:
        return
    try:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except (ImportError, OSError):
        pass


def being_recorded(path: Path) -> bool:
    """Whether a live writer holds :func:`lock_for_writing` on ``path``."""
    try:
        import fcntl
    except ImportError:
        return False
    try:
        with open(path, 'rb') as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    return False


def mcap_problem(path: Path) -> str | None:
    """What stops a reader from opening this MCAP file, or None when it looks complete (magic
    at both ends and a footer pointing into the file)."""
    problem = _mcap_problem(path)
    if problem is not None and being_recorded(path):
        return 'is being recorded right now (its MCAP footer comes when recording stops)'
    return problem


def _mcap_problem(path: Path) -> str | None:
    try:
        size = path.stat().st_size
        with open(path, 'rb') as f:
            head = f.read(8)
            if size >= FOOTER_LEN + 8:
                f.seek(size - FOOTER_LEN)
                tail = f.read(FOOTER_LEN)
            else:
                tail = b''
    except OSError as exc:
        return f'is not readable: {exc}'
    if size == 0:
        return 'is empty (0 bytes)'
    if head != MCAP_MAGIC[:len(head)] or len(head) < 8:
        return 'is not an MCAP file (bad magic at the start)'
    no_footer = ('has no MCAP footer (truncated, or the recorder stopped without closing'
                 ' the file)')
    if len(tail) != FOOTER_LEN or tail[-8:] != MCAP_MAGIC \
            or FRAME.unpack_from(tail) != (OP_FOOTER, FOOTER_BODY_LEN):
        return no_footer
    try:
        summary_start = read_record(Footer, tail[FRAME.size:-len(MCAP_MAGIC)]).summary_start
    except McapCorrupt:  # pragma: no cover - 20 bytes always parse
        return no_footer
    if summary_start and not 8 <= summary_start <= size - FOOTER_LEN:
        return f'has an MCAP footer pointing outside the file (summary at {summary_start})'
    return None


def sqlite_problem(path: Path) -> str | None:
    try:
        with open(path, 'rb') as f:
            head = f.read(16)
    except OSError as exc:
        return f'is not readable: {exc}'
    if not head:
        return 'is empty (0 bytes)'
    if head != SQLITE_MAGIC:
        return 'is not an SQLite database (bad header)'
    return None


def check_bag(path: str | os.PathLike[str]) -> BagLayout:
    """The layout of a bag that readers can open; else a :class:`BagError` naming the file
    and the problem (and ``stereofas bag repair`` where a repair can help)."""
    layout = find_bag(path)
    if layout.folder is not None and layout.metadata is None:
        hint = REPAIR_HINT.format(layout.folder)
        raise BagError(f'{layout.metadata_path} {layout.metadata_problem}; {hint}')
    for f in layout.files:
        if not f.is_file():
            raise BagError(f'{f}: expected the storage file listed in {METADATA_YAML}, got'
                           ' no such file')
        if layout.storage == 'mcap':
            problem = mcap_problem(f)
            if problem:
                repairable = 'no MCAP footer' in problem
                hint = f'; {REPAIR_HINT.format(layout.path)}' if repairable else ''
                raise BagError(f'{f} {problem}{hint}')
        else:
            problem = sqlite_problem(f)
            if problem:
                raise BagError(f'{f} {problem}')
    return layout
