"""Session metadata: who was recorded under which condition (subject, attack type, PAI,
lighting, distance, operator, notes), validated.

``subject_id`` and ``pai_id`` become path components, so they are restricted to a whitelist
that cannot name another folder.
"""

from __future__ import annotations

import math
import numbers
import os
import re
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass, fields
from enum import Enum
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.errors import SessionError
from stereofas_ros.files import read_text_file, yaml_problem

ID_MAX_LEN = 64
SHORT_TEXT_MAX_LEN = 256
NOTES_MAX_LEN = 2000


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
            raise SessionError('expected valid YAML session metadata, got:'
                               f' {yaml_problem(exc)}') from None
        return cls.from_dict(data)


def field_error(name: str, value: object) -> str | None:
    """Why ``value`` is refused for the metadata field ``name`` (None: accepted), by the
    rules of :meth:`SessionMetadata.create`: the recorder's parameter checks and the
    console's form use this one validator."""
    try:
        SessionMetadata.create(**{'subject_id': 'x', 'attack_type': 'live', name: value})
    except SessionError as exc:
        return str(exc)
    return None


def load_metadata(path: str | os.PathLike[str]) -> SessionMetadata:
    """Read metadata from a YAML file: a plain mapping or a ``session.yaml``."""
    p = Path(path)
    text = read_text_file(p, 'metadata', error=SessionError)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise SessionError(f'expected valid YAML in {p}, got: {yaml_problem(exc)}'
                           ) from None
    if isinstance(data, Mapping) and isinstance(data.get('metadata'), Mapping):
        data = data['metadata']
    try:
        return SessionMetadata.from_dict(data)
    except SessionError as exc:
        raise SessionError(f'{p}: {exc}') from None
