"""A recording campaign: the steps (attack type, PAI, lighting, distance, duration) every
subject goes through, read from YAML, and which of them a subject has done.

::

    name: spring-2027                 # optional
    required: [operator]              # form fields a step needs besides subject_id
    steps:
      - {attack_type: live, lighting: office, distance_m: 0.5, duration_s: 10}
      - {attack_type: print, pai_id: print-01, lighting: office, distance_m: 0.5,
         duration_s: 10}

A step is done for a subject when a finished session of that subject with the step's
metadata exists; a step with an attack other than ``live`` needs a ``pai_id``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.console.form import FIELDS, check_form
from stereofas_ros.errors import SessionError, StereofasError
from stereofas_ros.session import AttackType, SessionMetadata

STEP_FIELDS = ('attack_type', 'pai_id', 'lighting', 'distance_m')
_STEP_KEYS = (*STEP_FIELDS, 'duration_s', 'label')
_OPERATOR_FIELDS = tuple(f for f in FIELDS if f not in STEP_FIELDS)


@dataclass(frozen=True)
class Step:
    attack_type: str
    pai_id: str = ''
    lighting: str = ''
    distance_m: float = 0.0
    duration_s: float | None = None  # None: stopped by hand
    label: str = ''

    def metadata_fields(self) -> dict[str, Any]:
        return {'attack_type': self.attack_type, 'pai_id': self.pai_id,
                'lighting': self.lighting, 'distance_m': self.distance_m}

    def to_dict(self) -> dict[str, Any]:
        return {**self.metadata_fields(), 'duration_s': self.duration_s, 'label': self.label}


@dataclass(frozen=True)
class Protocol:
    steps: tuple[Step, ...]
    name: str = ''
    required: tuple[str, ...] = ()

    def step_metadata(self, index: int, form: Mapping[str, Any]) -> SessionMetadata:
        """The metadata of step ``index`` for the operator's form (subject, operator, notes;
        the step's own fields win). SessionError with the reason when incomplete or bad."""
        if not 0 <= index < len(self.steps):
            raise SessionError(f'expected a step in [1, {len(self.steps)}], got {index + 1}')
        step = self.steps[index]
        values = {k: v for k, v in form.items() if k in _OPERATOR_FIELDS}
        values.update(step.metadata_fields())
        missing = [n for n in ('subject_id', *self.required)
                   if not str(values.get(n, '')).strip()]
        if missing:
            raise SessionError(f'step {index + 1} is incomplete: expected'
                               f' {", ".join(missing)}, got none')
        result = check_form(values)
        if result.metadata is None:
            reasons = '; '.join(result.errors.values())
            raise SessionError(f'step {index + 1}: {reasons}')
        return result.metadata

    def done(self, subject_id: str, recorded: Iterable[SessionMetadata]) -> list[bool]:
        """Per step, whether ``subject_id`` has a session with the step's metadata."""
        seen = [m for m in recorded if m.subject_id == subject_id]
        return [any(_matches(s, m) for m in seen) for s in self.steps]


def _matches(step: Step, md: SessionMetadata) -> bool:
    return (md.attack_type.value == step.attack_type and md.pai_id == step.pai_id
            and md.lighting == step.lighting
            and math.isclose(md.distance_m, step.distance_m, abs_tol=1e-6))


def _step(raw: Any, n: int) -> Step:
    if not isinstance(raw, Mapping):
        raise SessionError(f'step {n}: expected a mapping, got {raw!r}')
    unknown = sorted(set(map(str, raw)) - set(_STEP_KEYS))
    if unknown:
        raise SessionError(f'step {n}: expected keys {list(_STEP_KEYS)}, got unknown'
                           f' {unknown}')
    if 'attack_type' not in raw:
        raise SessionError(f'step {n}: expected attack_type, got none')
    kw: dict[str, Any] = {k: raw[k] for k in STEP_FIELDS if k in raw and raw[k] is not None}
    try:
        md = SessionMetadata.create(subject_id='x', **kw)
    except StereofasError as exc:
        raise SessionError(f'step {n}: {exc}') from None
    if md.attack_type is not AttackType.LIVE and not md.pai_id:
        raise SessionError(f'step {n}: expected a pai_id for attack {md.attack_type.value},'
                           ' got none')
    duration = raw.get('duration_s')
    if duration is not None and (isinstance(duration, bool)
                                 or not isinstance(duration, (int, float))
                                 or not 0 < float(duration) <= 3600):
        raise SessionError(f'step {n}: expected duration_s in (0, 3600] s or none, got'
                           f' {duration!r}')
    return Step(md.attack_type.value, md.pai_id, md.lighting, md.distance_m,
                None if duration is None else float(duration), str(raw.get('label', '')))


def parse_protocol(data: Any, where: str = 'protocol') -> Protocol:
    if not isinstance(data, Mapping) or not isinstance(data.get('steps'), list) \
            or not data['steps']:
        raise SessionError(f'{where}: expected a mapping with a non-empty list of steps, got'
                           f' {data!r}')
    required = data.get('required', [])
    if not isinstance(required, list) or any(r not in _OPERATOR_FIELDS for r in required):
        raise SessionError(f'{where}: expected required as a list of {list(_OPERATOR_FIELDS)},'
                           f' got {required!r}')
    try:
        steps = tuple(_step(s, i + 1) for i, s in enumerate(data['steps']))
    except SessionError as exc:
        raise SessionError(f'{where}: {exc}') from None
    return Protocol(steps, str(data.get('name', '')), tuple(required))


def load_protocol(path: str | os.PathLike[str]) -> Protocol:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding='utf-8'))
    except OSError as exc:
        raise SessionError(f'expected a readable protocol file at {p}, got: {exc}') from None
    except yaml.YAMLError as exc:
        raise SessionError(f'expected valid YAML in {p}, got: {exc}') from None
    return parse_protocol(data, str(p))
