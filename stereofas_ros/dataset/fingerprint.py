"""Content hashes of a session's inputs: what decides whether a data-set build redoes it."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.contract import BAG_DIR, CALIBRATION_DIR, SESSION_YAML

CHUNK = 1 << 20


def hash_files(paths: list[Path], base: Path) -> str:
    """sha256 over the names (relative to ``base``) and contents of ``paths``."""
    h = hashlib.sha256()
    for p in sorted(paths):
        h.update(p.relative_to(base).as_posix().encode('utf-8') + b'\0')
        with open(p, 'rb') as f:
            h.update(hashlib.file_digest(f, 'sha256').digest())
    return h.hexdigest()


def hash_tree(folder: Path) -> str:
    """sha256 of every file under ``folder`` (its names and contents); of nothing if none."""
    files = [p for p in folder.rglob('*') if p.is_file()] if folder.is_dir() else []
    return hash_files(files, folder)


def hash_value(value: Mapping[str, Any]) -> str:
    """sha256 of a mapping's canonical YAML."""
    text = yaml.safe_dump(dict(value), sort_keys=True, default_flow_style=False)
    return hashlib.sha256(text.encode('utf-8')).hexdigest()


def session_fingerprint(folder: str | os.PathLike[str], options: Mapping[str, Any]
                        ) -> dict[str, str]:
    """The content hashes of a session's input: its bag, its calibration, its session.yaml
    (metadata and the stage parameters it recorded) and the build options (with the package
    version)."""
    f = Path(folder)
    session_yaml = f / SESSION_YAML
    return {
        'bag': hash_tree(f / BAG_DIR),
        'calibration': hash_tree(f / CALIBRATION_DIR),
        'session': hash_files([session_yaml], f) if session_yaml.is_file() else '',
        'options': hash_value(options),
    }
