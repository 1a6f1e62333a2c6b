"""A bag's session: the session folder of a recording (session.yaml, calibration/ beside the
bag folder) and its metadata, from the bag's custom data (``stereofas.session``) or that
session.yaml — for the offline tools (:func:`session_of`) and ``stereofas bag info``
(:func:`bag_session_info`), and the session.yaml completed after a repair
(:func:`complete_session_yaml`)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.bag import BagPlayback, bag_info
from stereofas_ros.contract import CALIBRATION_DIR, SESSION_KEY, SESSION_YAML
from stereofas_ros.errors import SessionError
from stereofas_ros.session.metadata import SessionMetadata
from stereofas_ros.session.session_file import read_session_yaml, write_session_yaml


def session_folder(bag_path: str | os.PathLike[str]) -> Path | None:
    """The session folder of a bag (a rosbag2 folder or a bare .mcap file): the folder beside
    the bag folder that holds session.yaml or calibration/ (for a bare file, also its own
    folder); None when there is none."""
    bag = Path(bag_path)
    folder = bag if bag.is_dir() else bag.parent
    candidates = [folder.parent] + ([] if bag.is_dir() else [folder])
    return next((c for c in candidates if (c / SESSION_YAML).is_file()
                 or (c / CALIBRATION_DIR).is_dir()), None)


@dataclass
class SessionInfo:
    """What is known about the session a bag belongs to."""

    folder: Path | None
    metadata: SessionMetadata | None
    extra: dict[str, Any]
    custom_data: dict[str, str]
    notes: list[str] = field(default_factory=list)


def session_of(bag: BagPlayback) -> SessionInfo:
    """The session folder and the metadata of an open bag: the bag's custom data
    ``stereofas.session``, else its session.yaml (problems with either become notes)."""
    session_dir = session_folder(bag.layout.folder or bag.layout.path)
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


def bag_session_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What ``stereofas bag info`` shows, as plain data: :func:`~stereofas_ros.bag.bag_info`
    plus ``'session', 'session_yaml', 'session_problem'`` (and ``'session_started'``,
    ``'session_stopped'`` when session.yaml has them).

    ``session`` is the session metadata (custom data ``stereofas.session``, else the
    ``session.yaml`` beside the bag folder); each topic's ``dropped`` comes from that
    session.yaml (None when unknown). Raises :class:`BagError` naming the file for a bag that
    does not read.
    """
    info = bag_info(path)
    info.update(session=None, session_yaml=None, session_problem=None)
    text = info['custom_data'].get(SESSION_KEY)
    if text:
        try:
            doc = yaml.safe_load(text)
            info['session'] = doc if isinstance(doc, dict) else None
        except yaml.YAMLError as exc:
            info['session_problem'] = f'custom data {SESSION_KEY} is not YAML: {exc}'
    folder = session_folder(info['path'])
    session_yaml = folder / SESSION_YAML if folder is not None else None
    if session_yaml is not None and session_yaml.is_file():
        info['session_yaml'] = str(session_yaml)
        try:
            meta, extra = read_session_yaml(session_yaml)
        except SessionError as exc:
            info['session_problem'] = str(exc)
        else:
            if info['session'] is None:
                info['session'] = meta.to_dict()
            topics = info['topics']
            for name, rec in (extra.get('topics') or {}).items():
                if name in topics and isinstance(rec, dict) and 'dropped' in rec:
                    topics[name]['dropped'] = rec['dropped']
            for key in ('started', 'stopped'):
                if key in extra:
                    info[f'session_{key}'] = str(extra[key])
    return info


def complete_session_yaml(bag_path: str | os.PathLike[str]) -> Path | None:
    """After ``bag repair``: fill in what a crash left out of the session.yaml beside the bag
    — ``stopped`` (the last message's time), ``topics`` (type, count, first/last, from the
    repaired bag; the recorded drops kept where known) and ``stop_reason`` — when it still
    says ``stopped: null``. Returns the file written, or None (no session.yaml, or it was
    complete)."""
    folder = session_folder(bag_path)
    if folder is None or not (folder / SESSION_YAML).is_file():
        return None
    meta, extra = read_session_yaml(folder)
    if extra.get('stopped') is not None:
        return None
    info = bag_info(bag_path)
    recorded = extra.get('topics')
    old: dict[str, Any] = recorded if isinstance(recorded, dict) else {}
    topics = {}
    for name, t in info['topics'].items():
        entry = old.get(name)
        prev: dict[str, Any] = entry if isinstance(entry, dict) else {}
        topics[name] = {'type': t['type'], 'count': t['count'],
                        'dropped': prev.get('dropped'), 'first_ns': t['first_ns'],
                        'last_ns': t['last_ns']}
    end = info['end_ns']
    extra['stopped'] = (datetime.fromtimestamp(end / 1e9, tz=timezone.utc)
                        if end is not None else None)
    extra['topics'] = topics
    extra.setdefault('stop_reason', 'the recording did not finish (crash or power loss);'
                     ' completed by stereofas bag repair from the bag')
    return write_session_yaml(folder, meta, extra)
