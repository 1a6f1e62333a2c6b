"""Which stage parameters an offline run uses: the ones the session recorded live (its
session.yaml ``pipeline`` section), a parameter file given with ``--params``, or — for a
session recorded before parameters were recorded — the defaults, with a note."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.contract import SESSION_YAML
from stereofas_ros.errors import ConfigError
from stereofas_ros.files import read_text_file, yaml_problem
from stereofas_ros.pipeline import PipelineParams
from stereofas_ros.session import SessionInfo

STAGES = ('depth', 'align')


def params_from_section(section: Mapping[str, Any], where: str) -> PipelineParams:
    """PipelineParams from a session.yaml ``pipeline`` section (its ``version``, ``source``
    and ``changes`` entries are information, not parameters)."""
    return PipelineParams.from_dict({k: v for k, v in section.items() if k in STAGES}, where)


def load_params_file(path: str | os.PathLike[str]) -> PipelineParams:
    """A ``--params`` file: YAML with ``depth:`` and/or ``align:`` mappings of stage
    parameters (a session.yaml, whose ``pipeline`` section is used, works too)."""
    text = read_text_file(path, 'YAML parameter', error=ConfigError)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f'expected a readable YAML parameter file at {path}, got:'
                          f' {yaml_problem(exc)}') from None
    section = data.get('pipeline', data) if isinstance(data, Mapping) else data
    if not isinstance(section, Mapping) or not any(k in section for k in STAGES):
        raise ConfigError(f'{path}: expected depth: and/or align: parameter mappings, got'
                          f' {sorted(section) if isinstance(section, Mapping) else section!r}')
    return params_from_section(section, str(path))


def choose_params(session: SessionInfo, params_file: str | os.PathLike[str] | None
                  ) -> tuple[PipelineParams, str, list[str]]:
    """(parameters, where they come from, notes) for processing ``session`` again."""
    if params_file is not None:
        return load_params_file(params_file), f'the parameter file {Path(params_file)}', []
    section = session.extra.get('pipeline')
    if not isinstance(section, Mapping) or not any(k in section for k in STAGES):
        return PipelineParams(), 'the defaults', [
            'the session recorded no stage parameters (recorded before they were, or without'
            ' the depth and alignment nodes): using the defaults (give --params FILE to'
            ' choose)']
    where = f'{SESSION_YAML} pipeline'
    params = params_from_section(section, where)
    missing = [s for s in STAGES if s not in section]
    notes = [f'the session recorded no {s} parameters: using the defaults for them'
             for s in missing]
    version = section.get('version')
    return params, f'the ones recorded live (stereofas_ros {version})', notes
