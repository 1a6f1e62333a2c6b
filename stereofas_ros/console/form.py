"""The session form: the recorder's parameters as the operator typed them, checked by the
recorder's own validator (``session.field_error``, ``SessionMetadata.create``), with one
reason per bad field."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from stereofas_ros.errors import StereofasError
from stereofas_ros.session import AttackType, SessionMetadata, field_error

# The recorder's metadata parameters (ros.recording.METADATA), the form's input names.
FIELDS = tuple(f.name for f in fields(SessionMetadata))


@dataclass
class FormResult:
    """The metadata when the form is valid, else a reason per field (``''``: the form)."""

    metadata: SessionMetadata | None
    errors: dict[str, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.metadata is not None


def _typed(values: Mapping[str, Any]) -> dict[str, Any]:
    """Browser text to the parameter types: distance_m a number when it reads as one."""
    out = {k: v for k, v in values.items() if k in FIELDS}
    d = out.get('distance_m')
    if isinstance(d, str):
        try:
            out['distance_m'] = float(d) if d.strip() else 0.0
        except ValueError:
            pass  # the validator names it
    return out


def check_form(values: Mapping[str, Any]) -> FormResult:
    """Validate a form; unknown keys are a form error, each bad field gets its reason."""
    unknown = sorted(set(values) - set(FIELDS))
    if unknown:
        return FormResult(None, {'': f'expected fields {list(FIELDS)}, got unknown {unknown}'})
    typed = _typed(values)
    errors: dict[str, str] = {}
    for name, value in typed.items():
        reason = field_error(name, value)
        if reason is not None:
            errors[name] = reason
    for name in ('subject_id', 'attack_type'):
        if name not in typed and name not in errors:
            errors[name] = f'expected {name}, got none'
    if errors:
        return FormResult(None, errors)
    try:
        return FormResult(SessionMetadata.create(**typed))
    except StereofasError as exc:  # a rule across fields, should there be one
        return FormResult(None, {'': str(exc)})


def form_schema() -> dict[str, Any]:
    """What the page needs to draw the form: the field names and the attack types."""
    return {'fields': list(FIELDS), 'attack_types': [a.value for a in AttackType]}
