"""A bag's session: the session metadata of a recording, from the bag's custom data
(``stereofas.session``) and the ``session.yaml`` beside the bag folder, added to what
:func:`~stereofas_ros.bag.bag_info` reports (``stereofas bag info``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import yaml

from stereofas_ros.bag import bag_info
from stereofas_ros.contract import SESSION_KEY, SESSION_YAML
from stereofas_ros.errors import SessionError
from stereofas_ros.session.metadata import read_session_yaml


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
    bag = Path(info['path'])
    folder = bag if bag.is_dir() else bag.parent
    session_yaml = folder.parent / SESSION_YAML
    if session_yaml.is_file():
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
