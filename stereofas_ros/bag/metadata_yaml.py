"""rosbag2's ``metadata.yaml``: reading it, and building it (per-file and per-topic counts,
times, QoS, type hashes, custom data) as ``ros2 bag`` and rosbags read it."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.contract import FILE_MODE
from stereofas_ros.errors import BagError
from stereofas_ros.files import atomic_write_text

METADATA_YAML = 'metadata.yaml'
METADATA_KEY = 'rosbag2_bagfile_information'
STORAGE_SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}
"""storage_identifier -> the suffix of its files."""


def read_metadata_yaml(folder: Path) -> tuple[dict[str, Any] | None, str | None]:
    """The ``rosbag2_bagfile_information`` mapping of ``folder/metadata.yaml``, or None and
    what is wrong with it (missing, not YAML, not a rosbag2 mapping ...)."""
    path = folder / METADATA_YAML
    if not path.exists():
        return None, 'is missing (the recording did not finish?)'
    try:
        doc = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError) as exc:
        return None, f'is not readable: {exc}'
    except yaml.YAMLError as exc:
        return None, f'is not valid YAML: {str(exc).splitlines()[0]}'
    info = doc.get(METADATA_KEY) if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        return None, f'expected a {METADATA_KEY} mapping, got {type(info).__name__}'
    if info.get('storage_identifier') not in STORAGE_SUFFIX:
        return None, (f'expected storage_identifier mcap or sqlite3, got '
                      f'{info.get("storage_identifier")!r}')
    paths = info.get('relative_file_paths')
    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        return None, f'expected a list of relative_file_paths, got {paths!r}'
    if not isinstance(info.get('topics_with_message_count', []), list):
        return None, 'expected a list of topics_with_message_count'
    return info, None


@dataclass(frozen=True)
class FileStats:
    """One storage file's messages: count and first/last timestamps (None when empty)."""

    name: str
    message_count: int
    start_ns: int | None
    end_ns: int | None


def topic_entry(name: str, msgtype: str, message_count: int, *,
                serialization_format: str = 'cdr', offered_qos_profiles: Any = None,
                type_description_hash: str = '') -> dict[str, Any]:
    """One ``topics_with_message_count`` item of metadata.yaml."""
    return {
        'topic_metadata': {
            'name': name,
            'type': msgtype,
            'serialization_format': serialization_format,
            'offered_qos_profiles': offered_qos_profiles if offered_qos_profiles is not None
            else [],
            'type_description_hash': type_description_hash,
        },
        'message_count': int(message_count),
    }


def rosbag2_metadata(storage: str, files: Sequence[FileStats],
                     topics: Sequence[Mapping[str, Any]], *,
                     custom_data: Mapping[str, str] | None = None, version: int = 9,
                     ros_distro: str = 'rosbags', compression_format: str = '',
                     compression_mode: str = '') -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping as ``ros2 bag`` and rosbags read it.

    ``topics``: items from :func:`topic_entry`. Empty bags get start 0 and duration 0.
    """
    starts = [f.start_ns for f in files if f.start_ns is not None]
    ends = [f.end_ns for f in files if f.end_ns is not None]
    start = min(starts) if starts else 0
    duration = max(0, max(ends) - start) if ends else 0

    def span(f: FileStats) -> tuple[int, int]:
        if f.start_ns is None or f.end_ns is None:
            return 0, 0
        return f.start_ns, max(0, f.end_ns - f.start_ns)

    return {
        'version': int(version),
        'storage_identifier': storage,
        'relative_file_paths': [f.name for f in files],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': sum(f.message_count for f in files),
        'topics_with_message_count': [dict(t) for t in topics],
        'compression_format': compression_format,
        'compression_mode': compression_mode,
        'files': [{'path': f.name,
                   'starting_time': {'nanoseconds_since_epoch': span(f)[0]},
                   'duration': {'nanoseconds': span(f)[1]},
                   'message_count': f.message_count} for f in files],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro,
    }


def metadata_yaml_text(info: Mapping[str, Any]) -> str:
    return yaml.safe_dump({METADATA_KEY: dict(info)}, sort_keys=False,
                          default_flow_style=False, allow_unicode=True)


def write_metadata_yaml(folder: str | os.PathLike[str], info: Mapping[str, Any]) -> Path:
    """Write ``folder/metadata.yaml`` atomically (temporary file + rename), mode 0600."""
    try:
        return atomic_write_text(Path(folder) / METADATA_YAML, metadata_yaml_text(info),
                                 mode=FILE_MODE, backup=False)
    except OSError as exc:
        raise BagError(f'expected to write {Path(folder) / METADATA_YAML}, got: {exc}') \
            from None


def old_topics(meta: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    """topic name -> its ``topic_metadata`` in an existing metadata mapping (None: none)."""
    out: dict[str, dict[str, Any]] = {}
    for t in (meta or {}).get('topics_with_message_count') or []:
        tm = t.get('topic_metadata') if isinstance(t, dict) else None
        if isinstance(tm, dict) and isinstance(tm.get('name'), str):
            out[tm['name']] = tm
    return out
