"""The session folder: ``<output_dir>/<YYYYmmddTHHMMSSZ>_<subject_id>`` (UTC, so folders sort
by start time), never reused, created with mode 0700 (the files in it are 0600: biometric
data)."""

from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path

from stereofas_ros.errors import SessionError
from stereofas_ros.files import mkdir_private
from stereofas_ros.session.metadata import SessionMetadata, validate_id

MAX_FOLDER_SUFFIX = 1000


def session_folder_name(start_time: datetime, subject_id: str) -> str:
    """``20261212T052012Z_subject-01``: UTC start time, then the subject.

    ``start_time`` must be timezone-aware (a naive time is ambiguous).
    """
    if not isinstance(start_time, datetime) or start_time.tzinfo is None \
            or start_time.utcoffset() is None:
        raise SessionError(f'expected a timezone-aware datetime, got {start_time!r}')
    validate_id(subject_id, 'subject_id')
    stamp = start_time.astimezone(timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    return f'{stamp}_{subject_id}'


def create_session_dir(output_dir: str | os.PathLike[str], metadata: SessionMetadata,
                       start_time: datetime) -> Path:
    """Create and return a new, empty session folder (mode 0700) in ``output_dir``.

    ``output_dir`` is created (0700) if missing. An existing folder is never reused: the name
    gets ``_2``, ``_3`` ... appended instead.
    """
    metadata.validate()
    base = session_folder_name(start_time, metadata.subject_id)
    out = Path(output_dir)
    try:
        if not out.is_dir():
            out.parent.mkdir(parents=True, exist_ok=True)
            mkdir_private(out)
    except OSError as exc:
        raise SessionError(f'expected a writable output folder {out}, got: {exc}') from None
    for i in range(1, MAX_FOLDER_SUFFIX + 1):
        name = base if i == 1 else f'{base}_{i}'
        candidate = out / name
        try:
            mkdir_private(candidate)
        except FileExistsError:
            continue
        except OSError as exc:
            raise SessionError(f'expected to create {candidate}, got: {exc}') from None
        if candidate.resolve().parent != out.resolve():  # pragma: no cover - symlink race
            raise SessionError(f'expected a session folder inside {out}, got {candidate}')
        return candidate
    raise SessionError(
        f'expected a free session folder name for {base} in {out}, got {MAX_FOLDER_SUFFIX} taken'
    )
