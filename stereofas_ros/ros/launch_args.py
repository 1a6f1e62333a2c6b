"""What the launch files share: launch arguments (text) as typed values with one clear error,
the ``/**`` parameters of the shipped node YAMLs, and the "a node that exits ends the launch"
handler. Imported by launch/*.launch.py (the launch package itself is imported lazily, so
this module loads without it)."""

from __future__ import annotations

import os
from collections.abc import Iterable
from typing import Any

import yaml


def flag(name: str, text: str) -> bool:
    """true/false/1/0 (ValueError naming the argument otherwise)."""
    value = text.strip().lower()
    if value not in ('true', 'false', '1', '0'):
        raise ValueError(f'{name}: expected true or false, got {text!r}')
    return value in ('true', '1')


def number(name: str, text: str, kind: type = float) -> Any:
    """A float (or, ``kind=int``, an integer) from an argument's text."""
    try:
        return kind(text)
    except ValueError:
        raise ValueError(f'{name}: expected {"an integer" if kind is int else "a number"},'
                         f' got {text!r}') from None


def yaml_params(paths: Iterable[str | os.PathLike[str]]) -> dict[str, Any]:
    """The /** parameters of these YAML files, later files winning."""
    merged: dict[str, Any] = {}
    for path in paths:
        with open(path, encoding='utf-8') as f:
            data = yaml.safe_load(f) or {}
        merged.update((data.get('/**') or {}).get('ros__parameters') or {})
    return merged


def required(name: str) -> list[Any]:
    """A node whose exit ends the launch (the others are stopped with SIGINT, so the
    recorder closes its session): a graph without it records nothing useful."""
    from launch.actions import EmitEvent
    from launch.events import Shutdown

    return [EmitEvent(event=Shutdown(reason=f'{name} has exited'))]
