"""The stage parameter dataclasses of ``pipeline.params`` as node parameters: one Param per
field (same name, default and description), and back. Nothing is declared twice."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any, TypeVar

from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline import DESCRIPTIONS, from_mapping
from stereofas_ros.ros.params import Param

T = TypeVar('T')


def stage_params(cls: type[Any], exclude: tuple[str, ...] = ()) -> list[Param]:
    """A Param for each field of the stage dataclass ``cls`` (a bad value is refused with the
    dataclass's own "expected X, got Y")."""
    default = cls()

    def check(name: str):
        def reason(value: Any) -> str | None:
            try:
                from_mapping(cls, {name: value}, 'parameter')
            except StereofasError as exc:
                return str(exc).removeprefix('parameter: ')
            return None
        return reason

    return [Param(f.name, getattr(default, f.name), DESCRIPTIONS.get(f.name, f.name),
                  check=check(f.name)) for f in fields(cls) if f.name not in exclude]


def stage_from_params(cls: type[T], values: Mapping[str, Any],
                      exclude: tuple[str, ...] = ()) -> T:
    """The stage dataclass from node parameter values (StereofasError on a bad combination)."""
    names = [f.name for f in fields(cls) if f.name not in exclude]  # type: ignore[arg-type]
    return from_mapping(cls, {n: values[n] for n in names}, 'parameters')
