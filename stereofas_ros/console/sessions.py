"""The sessions of an output folder: today's list for the page, and one session's counts
and drops (from its session.yaml, as the recorder wrote it)."""

from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from stereofas_ros.errors import StereofasError
from stereofas_ros.session import SessionMetadata, read_session_yaml


def session_record(folder: Path) -> dict[str, Any]:
    """One session: name, metadata, start / stop, per-topic counts and drops and totals
    (``stopped`` None while it records). Raises StereofasError when unreadable."""
    md, extra = read_session_yaml(folder)
    topics = {t: {'count': int(v.get('count', 0)), 'dropped': int(v.get('dropped', 0))}
              for t, v in (extra.get('topics') or {}).items()}
    return {'name': folder.name, 'metadata': md.to_dict(),
            'started': _text(extra.get('started')), 'stopped': _text(extra.get('stopped')),
            'topics': topics, 'messages': sum(v['count'] for v in topics.values()),
            'dropped': sum(v['dropped'] for v in topics.values())}


def _text(value: Any) -> str | None:
    return None if value is None else str(value)


class SessionIndex:
    """The sessions of one output folder, each session.yaml parsed again only when it
    changed (the page asks twice a second; a campaign has hundreds of sessions)."""

    def __init__(self) -> None:
        self._cache: dict[Path, tuple[int, dict[str, Any] | None]] = {}

    def record(self, folder: Path) -> dict[str, Any] | None:
        path = folder / 'session.yaml'
        try:
            mtime = path.stat().st_mtime_ns
        except OSError:
            return None
        cached = self._cache.get(folder)
        if cached is None or cached[0] != mtime:
            try:
                rec: dict[str, Any] | None = session_record(folder)
            except StereofasError:
                rec = None
            cached = self._cache[folder] = (mtime, rec)
        return cached[1]

    def sessions(self, output_dir: str | os.PathLike[str], day: str | None = None
                 ) -> list[dict[str, Any]]:
        """The readable sessions of ``output_dir`` started on ``day`` (UTC ``YYYYMMDD``,
        default today; ``''``: all), newest first; folders without a readable session.yaml
        are left out."""
        if day is None:
            day = datetime.now(timezone.utc).strftime('%Y%m%d')
        out = Path(output_dir)
        if not out.is_dir():
            return []
        records = (self.record(f) for f in sorted(out.iterdir(), reverse=True)
                   if f.name.startswith(day))
        return [r for r in records if r is not None]


def list_sessions(output_dir: str | os.PathLike[str], day: str | None = None
                  ) -> list[dict[str, Any]]:
    """:meth:`SessionIndex.sessions` without a cache."""
    return SessionIndex().sessions(output_dir, day)


def finished_metadata(records: list[dict[str, Any]]) -> list[SessionMetadata]:
    """The metadata of the finished sessions among ``records`` (for the protocol walk)."""
    return [SessionMetadata.from_dict(r['metadata']) for r in records if r['stopped']]


def session_folder_in(output_dir: str | os.PathLike[str], name: str) -> Path:
    """``output_dir/name`` for a session name from the page; refuses anything that is not
    a plain session folder of ``output_dir``."""
    folder = Path(output_dir) / name
    if '/' in name or name.startswith('.') or not (folder / 'session.yaml').is_file():
        raise StereofasError(f'expected a session of {output_dir}, got {name!r}')
    return folder
