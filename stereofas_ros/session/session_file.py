"""``session.yaml``: the session's metadata and what the recorder (or a tool) knows of it,
as plain YAML beside the bag."""

from __future__ import annotations

import numbers
import os
from collections.abc import Mapping
from datetime import date, datetime, timezone
from enum import Enum
from pathlib import Path, PurePath
from typing import Any

import yaml

from stereofas_ros.contract import FILE_MODE, SESSION_YAML
from stereofas_ros.errors import SessionError
from stereofas_ros.files import atomic_write_text, read_text_file, yaml_problem
from stereofas_ros.session.metadata import SessionMetadata

SESSION_FORMAT = 1


def _plain(value: Any, where: str) -> Any:
    """``value`` as plain YAML data (str, int, float, bool, None, list, dict)."""
    if value is None or isinstance(value, (str, bool)):
        return value
    if isinstance(value, Enum):
        return _plain(value.value, where)
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    if isinstance(value, datetime):
        if value.tzinfo is not None:
            value = value.astimezone(timezone.utc)
        return value.isoformat().replace('+00:00', 'Z')
    if isinstance(value, date):
        return value.isoformat()
    if isinstance(value, PurePath):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f'{where}.{k}') for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        items = sorted(value, key=str) if isinstance(value, (set, frozenset)) else value
        return [_plain(v, f'{where}[{i}]') for i, v in enumerate(items)]
    raise SessionError(
        f'expected plain data (str, number, bool, list, mapping, datetime, path) at {where},'
        f' got {type(value).__name__}'
    )


def session_to_dict(metadata: SessionMetadata,
                    extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``session.yaml`` mapping: ``format``, ``metadata``, then ``extra``'s keys."""
    metadata.validate()
    doc: dict[str, Any] = {'format': SESSION_FORMAT, 'metadata': metadata.to_dict()}
    for key, value in (extra or {}).items():
        k = str(key)
        if k in doc:
            raise SessionError(f'expected extra keys other than {sorted(doc)}, got {k!r}')
        doc[k] = _plain(value, k)
    return doc


def write_session_yaml(session_dir: str | os.PathLike[str], metadata: SessionMetadata,
                       extra: Mapping[str, Any] | None = None) -> Path:
    """Write ``session_dir/session.yaml`` atomically with mode 0600; return its path.

    ``extra`` holds what the recorder knows (start/stop time, topics, counts, drops,
    calibration files ...): plain data, datetimes and paths.
    """
    doc = session_to_dict(metadata, extra)
    text = ('# stereofas_ros recording session (biometric data: keep private)\n'
            + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True))
    try:
        return atomic_write_text(Path(session_dir) / SESSION_YAML, text, mode=FILE_MODE,
                                 backup=False)
    except OSError as exc:
        raise SessionError(f'expected to write {SESSION_YAML} in {session_dir}, got: {exc}') \
            from None


def read_session_yaml(path: str | os.PathLike[str]) -> tuple[SessionMetadata, dict[str, Any]]:
    """Read a ``session.yaml`` (or the folder holding it): the metadata and the rest."""
    p = Path(path)
    if p.is_dir():
        p = p / SESSION_YAML
    text = read_text_file(p, SESSION_YAML, error=SessionError)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SessionError(f'expected valid YAML in {p}, got: {yaml_problem(exc)}'
                           ) from None
    if not isinstance(data, dict) or not isinstance(data.get('metadata'), Mapping):
        raise SessionError(f'expected a mapping with a metadata mapping in {p}, got {data!r}')
    try:
        md = SessionMetadata.from_dict(data['metadata'])
    except SessionError as exc:
        raise SessionError(f'{p}: {exc}') from None
    extra = {k: v for k, v in data.items() if k not in ('format', 'metadata')}
    return md, extra
