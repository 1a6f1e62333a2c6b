"""Recording sessions: metadata, the session folder, ``session.yaml`` and the calibration copy.

A session is one subject recorded under one condition (attack type, PAI, lighting, distance).
Its folder is ``<output_dir>/<YYYYmmddTHHMMSSZ>_<subject_id>`` (UTC, so folders sort by start
time), never reused, created with mode 0700; the files in it are 0600: they hold biometric
data. ``subject_id`` and ``pai_id`` become path components, so they are restricted to a
whitelist that cannot name another folder.
"""

from __future__ import annotations

import math
import numbers
import os
import re
import unicodedata
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from datetime import date, datetime, timezone
from enum import Enum
from pathlib import Path, PurePath
from typing import Any

import yaml

from stereofas_ros.contract import CALIBRATION_DIR, DIR_MODE, FILE_MODE, SESSION_YAML
from stereofas_ros.errors import SessionError
from stereofas_ros.files import atomic_write_bytes, atomic_write_text, mkdir_private

SESSION_FORMAT = 1

ID_MAX_LEN = 64
SHORT_TEXT_MAX_LEN = 256
NOTES_MAX_LEN = 2000
MAX_FOLDER_SUFFIX = 1000


# ASCII only, starts with a letter or digit (so never '.', '..' or a hidden name), no '/'.
_ID_RE = re.compile(r'[A-Za-z0-9][A-Za-z0-9._-]{0,63}', re.ASCII)


class AttackType(Enum):
    """What is in front of the camera: a live face or a presentation attack instrument."""

    LIVE = 'live'
    PRINT = 'print'
    REPLAY = 'replay'
    PAPER_MASK = 'paper_mask'
    SILICONE_MASK = 'silicone_mask'
    RESIN_MASK = 'resin_mask'
    OTHER = 'other'

    @classmethod
    def parse(cls, value: AttackType | str) -> AttackType:
        if isinstance(value, AttackType):
            return value
        if isinstance(value, str):
            try:
                return cls(value.strip().lower())
            except ValueError:
                pass
        choices = ', '.join(a.value for a in cls)
        raise SessionError(f'expected an attack type ({choices}), got {value!r}')


# ---------------------------------------------------------------------------- validation

def validate_id(value: object, name: str, allow_empty: bool = False) -> str:
    """Check an identifier that becomes part of a path; return it.

    Allowed: ASCII letters, digits, ``.``, ``_``, ``-``; first character a letter or digit;
    at most 64 characters; no ``..``.
    """
    if not isinstance(value, str):
        raise SessionError(f'expected {name} to be a string, got {type(value).__name__}')
    if value == '' and allow_empty:
        return value
    if not _ID_RE.fullmatch(value) or '..' in value:
        raise SessionError(
            f'expected {name} of 1-{ID_MAX_LEN} characters from A-Z a-z 0-9 . _ - starting with'
            f' a letter or digit and without "..", got {value!r}'
        )
    return value


def validate_text(value: object, name: str, max_len: int = SHORT_TEXT_MAX_LEN,
                  multiline: bool = False) -> str:
    """Check a free-text field: a string, at most ``max_len`` characters, no control
    characters (newline and tab allowed when ``multiline``)."""
    if not isinstance(value, str):
        raise SessionError(f'expected {name} to be a string, got {type(value).__name__}')
    if len(value) > max_len:
        raise SessionError(f'expected {name} of at most {max_len} characters, got {len(value)}')
    allowed = '\n\t' if multiline else ''
    for ch in value:
        if ch in allowed:
            continue
        cat = unicodedata.category(ch)
        if cat in ('Cc', 'Cs') or (not multiline and cat in ('Zl', 'Zp')):
            raise SessionError(
                f'expected {name} without control characters, got {ch!r} in {value!r}'
            )
    return value


def _validate_distance(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SessionError(f'expected distance_m to be a number, got {type(value).__name__}')
    d = float(value)
    if not (math.isfinite(d) and d >= 0.0):
        raise SessionError(f'expected a finite distance_m >= 0, got {value!r}')
    return d


# ----------------------------------------------------------------------------- metadata

@dataclass(frozen=True)
class SessionMetadata:
    """What was recorded. ``distance_m``: subject to camera distance in metres, 0 = unknown."""

    subject_id: str
    attack_type: AttackType
    pai_id: str = ''
    lighting: str = ''
    distance_m: float = 0.0
    operator: str = ''
    notes: str = ''

    @classmethod
    def create(cls, **kwargs: Any) -> SessionMetadata:
        """Build from keyword arguments (``attack_type`` may be its string value); validate."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise SessionError(
                f'expected session metadata fields {sorted(names)}, got unknown {unknown}'
            )
        missing = [n for n in ('subject_id', 'attack_type') if n not in kwargs]
        if missing:
            raise SessionError(f'expected {" and ".join(missing)}, got none')
        kw = dict(kwargs)
        kw['attack_type'] = AttackType.parse(kw['attack_type'])
        if 'distance_m' in kw:
            kw['distance_m'] = _validate_distance(kw['distance_m'])
        md = cls(**kw)
        md.validate()
        return md

    def validate(self) -> None:
        validate_id(self.subject_id, 'subject_id')
        if not isinstance(self.attack_type, AttackType):
            raise SessionError(
                f'expected attack_type to be an AttackType, got {self.attack_type!r}'
            )
        validate_id(self.pai_id, 'pai_id', allow_empty=True)
        validate_text(self.lighting, 'lighting')
        _validate_distance(self.distance_m)
        validate_text(self.operator, 'operator')
        validate_text(self.notes, 'notes', max_len=NOTES_MAX_LEN, multiline=True)

    def to_dict(self) -> dict[str, Any]:
        return {
            'subject_id': self.subject_id,
            'attack_type': self.attack_type.value,
            'pai_id': self.pai_id,
            'lighting': self.lighting,
            'distance_m': float(self.distance_m),
            'operator': self.operator,
            'notes': self.notes,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SessionMetadata:
        if not isinstance(data, Mapping):
            raise SessionError(
                f'expected session metadata as a mapping, got {type(data).__name__}'
            )
        return cls.create(**{str(k): v for k, v in data.items()})

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, allow_unicode=True)

    @classmethod
    def from_yaml(cls, text: str) -> SessionMetadata:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise SessionError(f'expected valid YAML session metadata, got: {exc}') from None
        return cls.from_dict(data)


def load_metadata(path: str | os.PathLike[str]) -> SessionMetadata:
    """Read metadata from a YAML file: a plain mapping or a ``session.yaml``."""
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except OSError as exc:
        raise SessionError(f'expected a readable metadata file at {p}, got: {exc}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SessionError(f'expected valid YAML in {p}, got: {exc}') from None
    if isinstance(data, Mapping) and isinstance(data.get('metadata'), Mapping):
        data = data['metadata']
    try:
        return SessionMetadata.from_dict(data)
    except SessionError as exc:
        raise SessionError(f'{p}: {exc}') from None


# ------------------------------------------------------------------------ session folder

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


# ------------------------------------------------------------------------- session.yaml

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
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except OSError as exc:
        raise SessionError(f'expected a readable {SESSION_YAML} at {p}, got: {exc}') from None
    except yaml.YAMLError as exc:
        raise SessionError(f'expected valid YAML in {p}, got: {exc}') from None
    if not isinstance(data, dict) or not isinstance(data.get('metadata'), Mapping):
        raise SessionError(f'expected a mapping with a metadata mapping in {p}, got {data!r}')
    try:
        md = SessionMetadata.from_dict(data['metadata'])
    except SessionError as exc:
        raise SessionError(f'{p}: {exc}') from None
    extra = {k: v for k, v in data.items() if k not in ('format', 'metadata')}
    return md, extra


# -------------------------------------------------------------------------- calibration

def copy_calibration(files: Iterable[str | os.PathLike[str]],
                     dest_dir: str | os.PathLike[str]) -> list[Path]:
    """Copy calibration files into ``dest_dir/calibration/`` (folder 0700, files 0600).

    Missing files (and folders) are skipped; the returned list holds only the copies made, in
    the order given. Two sources with the same name are kept apart as ``name_2.ext`` ...
    A file that exists but cannot be read raises :class:`SessionError`.
    """
    dest = Path(dest_dir) / CALIBRATION_DIR
    try:
        if not dest.is_dir():
            mkdir_private(dest)
        else:
            os.chmod(dest, DIR_MODE)
    except FileExistsError:
        raise SessionError(f'expected {dest} to be a folder, got a file') from None
    except OSError as exc:
        raise SessionError(f'expected to create {dest}, got: {exc}') from None
    copied: list[Path] = []
    used: set[str] = set()
    for f in files:
        src = Path(f)
        if not src.is_file():
            continue
        try:
            data = src.read_bytes()
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise SessionError(f'expected a readable calibration file {src}, got: {exc}') \
                from None
        name = src.name
        i = 1
        while name in used:
            i += 1
            name = f'{src.stem}_{i}{src.suffix}'
        used.add(name)
        target = dest / name
        atomic_write_bytes(target, data, mode=FILE_MODE, backup=False)
        try:  # keep the calibration's time stamps
            st = src.stat()
            os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
        except OSError:
            pass
        copied.append(target)
    return copied
