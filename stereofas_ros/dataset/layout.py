"""The data-set folder and the session folders it is built from.

::

    OUT/
      manifest.csv, manifest.parquet   one row per frame (MANIFEST_COLUMNS)
      sessions.csv                     one row per session found: status (ok / the error),
                                       counts
      dataset.yaml                     package version, build options, counts, time
      sessions/<session>/              the session as ``stereofas export`` writes it (rgb/,
                                       ir/, depth/, rgbi/, index.csv, session.yaml,
                                       calibration/), plus crops/{rgb,ir,depth}/,
                                       frames.parquet (its manifest rows) and build.yaml
                                       (the input's content hashes, status)
      protocols/<name>/{train,dev,test}.csv
      report.html, charts/*.png

``<session>`` is the session folder's path under SESSIONS_ROOT (``/``-separated).
"""

from __future__ import annotations

import os
from pathlib import Path

from stereofas_ros.contract import BAG_DIR, SESSION_YAML
from stereofas_ros.errors import StereofasError

SESSIONS_DIR = 'sessions'
MANIFEST_CSV = 'manifest.csv'
MANIFEST_PARQUET = 'manifest.parquet'
SESSIONS_CSV = 'sessions.csv'
DATASET_YAML = 'dataset.yaml'
BUILD_YAML = 'build.yaml'
FRAMES_PARQUET = 'frames.parquet'
CROPS_DIR = 'crops'
CROP_IMAGES = ('rgb', 'ir', 'depth')
PROTOCOLS_DIR = 'protocols'
SPLITS = ('train', 'dev', 'test')
REPORT_HTML = 'report.html'
CHARTS_DIR = 'charts'


def find_sessions(root: str | os.PathLike[str]) -> list[tuple[str, Path]]:
    """Every session folder under ``root`` (a folder with ``bag/`` and ``session.yaml``, as
    the recorder leaves it), as (name, folder), sorted by name; ``root`` itself may be one.
    Folders inside a session folder are not searched."""
    top = Path(root)
    if not top.is_dir():
        raise StereofasError(f'expected a folder of sessions, got {top}'
                             f' ({"a file" if top.exists() else "nothing there"})')
    found = []
    for folder, dirs, files in os.walk(top, followlinks=False):
        here = Path(folder)
        if SESSION_YAML in files and BAG_DIR in dirs:
            rel = here.relative_to(top).as_posix()
            found.append((rel if rel != '.' else here.name, here))
            dirs[:] = []
        else:
            dirs[:] = sorted(d for d in dirs if not d.startswith('.'))
    return sorted(found)
