"""Repair after a crash: make a bag readable again, keeping everything it held.

A recorder killed mid-session leaves an MCAP file without its summary section and footer, and
the ``metadata.yaml`` that :class:`~stereofas_ros.bag.writer.BagWriter` writes early and
refreshes while recording (storage, files, topics, custom data, counts so far).
:func:`repair_bag` rebuilds each damaged MCAP with :func:`~stereofas_ros.bag.rebuild.
rebuild_mcap` next to the old one (``<name>.mcap.repaired``), checks that rosbags reads it
back, keeps the original as ``<name>.mcap.orig`` and swaps the new file in atomically, then
rebuilds ``metadata.yaml`` with the real counts. Nothing is ever deleted. A complete bag is
left untouched.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

import yaml
from rosbags.rosbag2.storage_mcap import McapReader

from stereofas_ros.bag.layout import BagLayout, find_bag, mcap_problem, sqlite_problem
from stereofas_ros.bag.mcaprecords import ChannelInfo, McapCorrupt, McapScan, SchemaInfo
from stereofas_ros.bag.mcapsummary import mcap_file_scan
from stereofas_ros.bag.mcapverify import verify_mcap
from stereofas_ros.bag.metadata_yaml import (
    METADATA_KEY,
    METADATA_YAML,
    FileStats,
    old_topics,
    rosbag2_metadata,
    topic_entry,
    write_metadata_yaml,
)
from stereofas_ros.bag.rebuild import rebuild_mcap
from stereofas_ros.bag.sqlite import sqlite_scan
from stereofas_ros.bag.typestore import hash_from_msgdef
from stereofas_ros.contract import FILE_MODE
from stereofas_ros.errors import BagError


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_bag` did. ``action``: 'none', 'metadata' (metadata.yaml rebuilt) or
    'rebuilt' (MCAP files rebuilt too). ``backups``: the originals kept (``*.orig``)."""

    path: Path
    action: str
    storage: str
    topics: dict[str, int]
    message_count: int
    start_ns: int | None
    end_ns: int | None
    rebuilt: tuple[Path, ...] = ()
    backups: tuple[Path, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def changed(self) -> bool:
        return self.action != 'none'

    def summary(self) -> str:
        if self.action == 'none':
            head = f'{self.path}: nothing to repair ({self.message_count} messages,' \
                f' {len(self.topics)} topics)'
        else:
            what = ('rebuilt ' + ', '.join(p.name for p in self.rebuilt) + ' and metadata.yaml'
                    if self.rebuilt else 'rebuilt metadata.yaml')
            head = f'{self.path}: {what}; {self.message_count} messages on' \
                f' {len(self.topics)} topics'
            if self.start_ns is not None and self.end_ns is not None:
                head += f', {(self.end_ns - self.start_ns) / 1e9:.3f} s'
        lines = [head]
        lines += [f'  {t}: {n}' for t, n in sorted(self.topics.items())]
        lines += [f'  kept the original as {b}' for b in self.backups]
        lines += [f'  note: {n}' for n in self.notes]
        return '\n'.join(lines)


def _free_name(path: Path, suffix: str) -> Path:
    candidate = path.with_name(path.name + suffix)
    i = 2
    while candidate.exists():
        candidate = path.with_name(f'{path.name}{suffix}{i}')
        i += 1
    return candidate


def _swap_in(original: Path, repaired: Path) -> Path:
    """Keep ``original`` as ``<name>.orig`` and atomically put ``repaired`` in its place."""
    backup = _free_name(original, '.orig')
    try:
        try:
            os.link(original, backup)  # so that the name never points at nothing
        except OSError:  # no hard links here: a moment without the file
            os.rename(original, backup)
        os.replace(repaired, original)
        os.chmod(backup, FILE_MODE)
        _fsync_dir(original.parent)
    except OSError as exc:
        raise BagError(f'expected to replace {original} by {repaired} (keeping {backup}),'
                       f' got: {exc}') from None
    return backup


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _qos_from_channel(ch: ChannelInfo, version: int) -> Any:
    text = ch.metadata.get('offered_qos_profiles', '')
    if version < 9:
        return text
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return value if isinstance(value, list) else []


def _hash_for(schema: SchemaInfo | None, msgtype: str) -> str:
    if schema is None or not schema.data:
        return ''
    try:
        return hash_from_msgdef(msgtype, schema.data)
    except BagError:
        return ''


def _topics_from_scans(scans: Sequence[McapScan], old: Mapping[str, Any] | None,
                       version: int) -> list[dict[str, Any]]:
    previous = old_topics(old)
    entries: dict[str, dict[str, Any]] = {}
    for scan in scans:
        for cid, ch in sorted(scan.channels.items()):
            schema = scan.schemas.get(ch.schema_id)
            msgtype = schema.name if schema else ''
            n = scan.channel_counts.get(cid, 0)
            if ch.topic in entries:
                entries[ch.topic]['message_count'] += n
                continue
            prev = previous.get(ch.topic)
            if prev is not None and prev.get('type') == msgtype:
                entry = {'topic_metadata': dict(prev), 'message_count': n}
            else:
                entry = topic_entry(
                    ch.topic, msgtype, n, serialization_format=ch.message_encoding,
                    offered_qos_profiles=_qos_from_channel(ch, version),
                    type_description_hash=_hash_for(schema, msgtype))
            entries[ch.topic] = entry
    return list(entries.values())


def _metadata_agrees(meta: Mapping[str, Any] | None, layout: BagLayout,
                     counts: Mapping[str, int]) -> bool:
    if meta is None:
        return False
    names = [PurePath(p).name for p in meta.get('relative_file_paths', [])]
    if names != [f.name for f in layout.files]:
        return False
    try:
        stored = {t['topic_metadata']['name']: int(t['message_count'])
                  for t in meta.get('topics_with_message_count') or []}
        total = int(meta.get('message_count', -1))
        int(meta['duration']['nanoseconds'])
        int(meta['starting_time']['nanoseconds_since_epoch'])
    except (KeyError, TypeError, ValueError):
        return False
    return stored == dict(counts) and total == sum(counts.values())


def repair_bag(path: str | os.PathLike[str]) -> RepairReport:
    """Make a bag readable again after a crash; a complete bag is left as it is.

    For each MCAP file without a footer (or with a summary that does not read, or a chunk
    that fails its CRC: those chunks are dropped, never passed on): rebuild it
    from its complete records (see the module docstring), keep the original as
    ``<name>.mcap.orig``. Then rebuild ``metadata.yaml`` from the files (real per-topic
    counts, start time, duration), keeping the custom data and topic metadata (QoS, type
    hashes) of the one written while recording. SQLite bags get their metadata.yaml rebuilt
    from the database. Raises :class:`BagError` when there is nothing readable to rebuild
    from.
    """
    layout = find_bag(path)
    folder = layout.folder
    old = layout.metadata
    if old is None and folder is not None and (folder / METADATA_YAML).exists():
        try:  # unusable as metadata, but its custom data may still be there
            doc = yaml.safe_load((folder / METADATA_YAML).read_text(encoding='utf-8'))
            cand = doc.get(METADATA_KEY) if isinstance(doc, dict) else None
            old = cand if isinstance(cand, dict) else None
        except (OSError, UnicodeDecodeError, yaml.YAMLError):
            old = None
    try:
        version = int((old or {}).get('version', 9))
    except (TypeError, ValueError):
        version = 9
    notes: list[str] = []
    if folder is not None:
        stale = [*folder.glob(f'.{METADATA_YAML}.*.tmp'), *folder.glob(f'{METADATA_YAML}.tmp')]
        for p in stale:  # our own temporary metadata files, never data
            p.unlink()
        if stale:
            notes.append(f'removed {len(stale)} stale temporary metadata file(s)')

    if layout.storage == 'sqlite3':
        topics_all: list[dict[str, Any]] = []
        files: list[FileStats] = []
        for f in layout.files:
            problem = sqlite_problem(f) if f.exists() else 'is missing'
            if problem:
                raise BagError(f'{f} {problem}')
            topics, stats = sqlite_scan(f, old, version)
            files.append(stats)
            by_name = {t['topic_metadata']['name']: t for t in topics_all}
            for t in topics:
                name = t['topic_metadata']['name']
                if name in by_name:
                    by_name[name]['message_count'] += t['message_count']
                else:
                    topics_all.append(t)
        sq_counts = {t['topic_metadata']['name']: t['message_count'] for t in topics_all}
        return _finish_metadata(layout, old, 'sqlite3', files, topics_all, sq_counts, version,
                                (), (), notes, custom=None)

    scans: list[McapScan] = []
    rebuilt: list[Path] = []
    backups: list[Path] = []
    pending: list[tuple[Path, Path]] = []
    for f in layout.files:
        if not f.exists():
            raise BagError(f'{f}: expected the storage file listed in {METADATA_YAML}, got'
                           ' no such file')
        problem = mcap_problem(f)
        if problem is None:
            try:
                scan = _complete_scan(f)
                check = verify_mcap(f)  # a complete file can still hold flipped bytes
                if check.chunks_bad:
                    raise McapCorrupt(f'{check.chunks_bad} of {check.chunks} chunks fail'
                                      ' their CRC')
                scans.append(scan)
                continue
            except McapCorrupt as exc:
                problem = f'has an unreadable summary or chunks ({exc})'
        if 'being recorded' in problem:
            raise BagError(f'{f} {problem}; stop the recording before repairing it')
        if 'bad magic' in problem or 'empty' in problem:
            raise BagError(f'{f} {problem}: nothing to rebuild it from')
        repaired = f.with_name(f.name + '.repaired')
        if repaired.exists():
            repaired.unlink()  # left over from an interrupted repair: our own output
        custom = (old or {}).get('custom_data')

        def serialized(scan: McapScan, custom: Any = custom) -> str:
            if not custom and scan.rosbag2_metadata:
                custom_here = scan.rosbag2_metadata.get('custom_data')
            else:
                custom_here = custom
            info = rosbag2_metadata(
                'mcap', [FileStats(scan.path.name, scan.message_count, scan.start_ns,
                                   scan.end_ns)],
                _topics_from_scans([scan], old, version), custom_data=custom_here,
                version=version)
            return yaml.safe_dump(info, sort_keys=False, default_flow_style=False,
                                  allow_unicode=True).strip()

        scan = rebuild_mcap(f, repaired, serialized)
        _verify_mcap(repaired, scan)
        scans.append(scan)
        pending.append((f, repaired))
        notes += [f'{f.name}: {n}' for n in scan.notes]
        if not scan.complete_data_section:
            notes.append(f'{f.name}: {scan.message_count} messages recovered'
                         + (f' ({scan.salvaged_messages} from cut-off chunks)'
                            if scan.salvaged_messages else '')
                         + (f', {scan.dropped_bytes} bytes of cut-off records dropped'
                            if scan.dropped_bytes else ''))
    for f, repaired in pending:
        backups.append(_swap_in(f, repaired))
        rebuilt.append(f)
    topics = _topics_from_scans(scans, old, version)
    counts: dict[str, int] = {}
    for t in topics:
        counts[t['topic_metadata']['name']] = t['message_count']
    files_stats = [FileStats(s.path.name, s.message_count, s.start_ns, s.end_ns)
                   for s in scans]
    custom = (old or {}).get('custom_data')
    if not custom:
        custom = next((s.rosbag2_metadata.get('custom_data') for s in scans
                       if s.rosbag2_metadata and s.rosbag2_metadata.get('custom_data')), None)
    return _finish_metadata(layout, old, 'mcap', files_stats, topics, counts, version,
                            tuple(rebuilt), tuple(backups), notes, custom=custom)


def _rosbags_counts(path: Path) -> dict[int, int]:
    """channel id -> messages, as rosbags (the project's bag reader) reads the file's summary;
    raises McapCorrupt when rosbags does not open it."""
    reader = McapReader(path)
    try:
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several error types
        raise McapCorrupt(str(exc)) from None
    try:
        stats = reader.statistics
        if stats is None:
            raise McapCorrupt('expected MCAP statistics, got none')
        return {int(c): int(n) for c, n in stats.channel_message_counts.items()}
    finally:
        reader.close()


def _complete_scan(path: Path) -> McapScan:
    """What a complete MCAP holds (its summary), once rosbags has opened it too."""
    _rosbags_counts(path)
    return mcap_file_scan(path)


def _verify_mcap(path: Path, scan: McapScan) -> None:
    """Open the rebuilt file with rosbags: its summary must agree with what was written."""
    try:
        counts = _rosbags_counts(path)
    except McapCorrupt as exc:
        raise BagError(f'{path}: the rebuilt file does not read back ({exc}); the original'
                       ' is unchanged') from None
    want = {k: v for k, v in scan.channel_counts.items() if v}
    got = {k: v for k, v in counts.items() if v}
    if want != got or sum(counts.values()) != scan.message_count:
        raise BagError(f'{path}: expected {scan.message_count} messages in the rebuilt file,'
                       f' got {sum(counts.values())}; the original is unchanged')


def _finish_metadata(layout: BagLayout, old: Mapping[str, Any] | None, storage: str,
                     files: Sequence[FileStats], topics: Sequence[dict[str, Any]],
                     counts: Mapping[str, int], version: int, rebuilt: tuple[Path, ...],
                     backups: tuple[Path, ...], notes: list[str],
                     custom: Any) -> RepairReport:
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    total = sum(f.message_count for f in files)
    if custom is None and old is not None:
        custom = old.get('custom_data')
    action = 'rebuilt' if rebuilt else 'none'
    if layout.folder is not None and (rebuilt or not _metadata_agrees(layout.metadata, layout,
                                                                      counts)):
        info = rosbag2_metadata(
            storage, files, topics, custom_data=custom if isinstance(custom, dict) else None,
            version=version, ros_distro=str((old or {}).get('ros_distro') or 'rosbags'))
        write_metadata_yaml(layout.folder, info)
        _fsync_dir(layout.folder)
        action = 'rebuilt' if rebuilt else 'metadata'
    return RepairReport(layout.path, action, storage, dict(counts), total,
                        min(starts) if starts else None, max(ends) if ends else None,
                        rebuilt, backups, tuple(notes))
