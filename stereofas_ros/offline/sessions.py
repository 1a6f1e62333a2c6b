"""The session a bag belongs to: its folder, metadata and session.yaml."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stereofas_ros.bag import BagPlayback
from stereofas_ros.contract import (
    CALIBRATION_DIR,
    SESSION_KEY,
    SESSION_YAML,
)
from stereofas_ros.errors import SessionError
from stereofas_ros.session import (
    SessionMetadata,
    read_session_yaml,
)


@dataclass
class SessionInfo:
    """What is known about the session a bag belongs to."""

    folder: Path | None
    metadata: SessionMetadata | None
    extra: dict[str, Any]
    custom_data: dict[str, str]
    notes: list[str] = field(default_factory=list)


def session_of(bag: BagPlayback) -> SessionInfo:
    """The session folder (holding session.yaml or calibration/ beside the bag folder) and
    the metadata: the bag's custom data ``stereofas.session``, else its session.yaml."""
    layout = bag.layout
    folder = layout.folder if layout.folder is not None else layout.path.parent
    candidates = [folder.parent] + ([folder] if layout.folder is None else [])
    session_dir = next((c for c in candidates if (c / SESSION_YAML).is_file()
                        or (c / CALIBRATION_DIR).is_dir()), None)
    notes: list[str] = []
    meta = None
    extra: dict[str, Any] = {}
    custom = bag.custom_data
    if custom.get(SESSION_KEY):
        try:
            meta = SessionMetadata.from_yaml(custom[SESSION_KEY])
        except SessionError as exc:
            notes.append(f'custom data {SESSION_KEY} of {bag.path}: {exc}')
    if session_dir is not None and (session_dir / SESSION_YAML).is_file():
        try:
            file_meta, extra = read_session_yaml(session_dir)
            meta = meta or file_meta
        except SessionError as exc:
            notes.append(str(exc))
    return SessionInfo(session_dir, meta, extra, custom, notes)
