"""One session into the data set: the task a Dask worker (or the ``--workers 1`` loop) runs.

The session is exported as ``stereofas export`` does (depth and D2C computed with its
recorded calibration and stage parameters where the bag has no aligned topics), then each
frame gets its face box, quality figures and face crops. Everything is written into a hidden
``.<name>.partial`` folder beside the final one and renamed at the end, so a session folder in
the data set is always complete; its ``build.yaml`` records the input's content hashes, and a
later build with the same hashes reuses it.
"""

from __future__ import annotations

import csv
import os
import shutil
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from stereofas_ros.contract import BAG_DIR, FILE_MODE
from stereofas_ros.dataset.fingerprint import session_fingerprint
from stereofas_ros.dataset.layout import (
    BUILD_YAML,
    CROP_IMAGES,
    CROPS_DIR,
    FRAMES_PARQUET,
    SESSIONS_DIR,
)
from stereofas_ros.dataset.loader import read_image
from stereofas_ros.dataset.manifest import manifest_table, write_parquet
from stereofas_ros.dataset.options import BuildOptions
from stereofas_ros.errors import StereofasError
from stereofas_ros.files import atomic_write_text, makedirs_private, mkdir_private
from stereofas_ros.offline import encode_png, export_bag, write_private
from stereofas_ros.quality import FaceBox, FrameQuality, crop_face, detect_face, frame_quality
from stereofas_ros.session import SessionMetadata, read_session_yaml

OK = 'ok'


@dataclass
class SessionResult:
    """What became of one session: ``status`` 'ok' or the error; ``reused``: an earlier
    build's output with the same input hashes was kept."""

    session: str
    status: str
    frames: int = 0
    face_frames: int = 0
    reused: bool = False
    wall_s: float = 0.0
    cpu_s: float = 0.0  # CPU time of the thread that ran the task
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status == OK


def session_output(out: str | os.PathLike[str], name: str) -> Path:
    return Path(out) / SESSIONS_DIR / name


def _read_record(dest: Path) -> dict[str, Any] | None:
    try:
        doc = yaml.safe_load((dest / BUILD_YAML).read_text())
    except (OSError, yaml.YAMLError):
        return None
    return doc if isinstance(doc, dict) else None


def _write_record(dest: Path, record: dict[str, Any]) -> None:
    atomic_write_text(dest / BUILD_YAML, yaml.safe_dump(record, sort_keys=False),
                      mode=FILE_MODE, backup=False)


def _remove(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


def face_rows(folder: Path, name: str, prefix: str, meta: SessionMetadata,
              options: BuildOptions) -> list[dict[str, Any]]:
    """Face box, quality and crops of every frame of an exported session ``folder``; the
    manifest rows, paths prefixed with ``prefix`` (the folder's place in the data set)."""
    with open(folder / 'index.csv', newline='') as f:
        frames = list(csv.DictReader(f))
    for sub in CROP_IMAGES:
        makedirs_private(folder / CROPS_DIR / sub)
    ident = {'session': name, 'subject_id': meta.subject_id,
             'attack_type': meta.attack_type.value, 'pai_id': meta.pai_id,
             'lighting': meta.lighting, 'distance_m': float(meta.distance_m)}
    rows, box = [], None
    for i, fr in enumerate(frames):
        paths = {k: fr[k] for k in ('rgb', 'ir', 'depth', 'rgbi')}
        crops = dict.fromkeys(('crop_rgb', 'crop_ir', 'crop_depth'), '')
        quality = None
        if paths['rgb'] and paths['ir'] and paths['depth']:
            rgb, ir, depth = (read_image(folder / paths[m], m) for m in CROP_IMAGES)
            if i % options.detect_every == 0:
                box = detect_face(rgb)
            quality = frame_quality(rgb, ir, depth, box) if box is not None else None
            if quality is not None and quality.box is not None:
                crops = _write_crops(folder, Path(paths['rgb']).name, quality.box,
                                     (rgb, ir, depth), options, prefix)
        figures = (quality or FrameQuality(box=None)).to_row()
        rows.append({**ident, 'frame': int(fr['frame']), 'stamp_ns': int(fr['stamp_ns']),
                     **{k: f'{prefix}/{v}' if v else '' for k, v in paths.items()}, **crops,
                     **figures})
    return rows


def _write_crops(folder: Path, fname: str, box: FaceBox, images: tuple[np.ndarray, ...],
                 options: BuildOptions, prefix: str) -> dict[str, str]:
    out = {}
    for sub, img in zip(CROP_IMAGES, images, strict=True):
        crop = crop_face(img, box, options.crop_size, nearest=sub == 'depth',
                         scale=options.crop_scale)
        rel = f'{CROPS_DIR}/{sub}/{fname}'
        write_private(folder / rel, encode_png(crop, color=sub == 'rgb'), overwrite=True)
        out[f'crop_{sub}'] = f'{prefix}/{rel}'
    return out


def build_session(session_dir: str, name: str, out: str, options: BuildOptions,
                  force: bool = False) -> SessionResult:
    """The session folder ``session_dir`` into the data set ``out`` as session ``name``;
    never raises for a problem of the session: the result carries the error."""
    t0, c0 = time.perf_counter(), time.thread_time()
    folder = Path(session_dir)
    dest = session_output(out, name)
    partial = dest.with_name(f'.{dest.name}.partial')
    fingerprint = session_fingerprint(folder, options.to_dict())
    record = _read_record(dest)
    if not force and record is not None and record.get('fingerprint') == fingerprint:
        return SessionResult(name, record.get('status', 'unknown'), record.get('frames', 0),
                             record.get('face_frames', 0), reused=True,
                             wall_s=time.perf_counter() - t0)
    cv2.setNumThreads(1)  # one task per core already
    _remove(partial)
    try:
        makedirs_private(dest.parent)
        meta, _ = read_session_yaml(folder)
        report = export_bag(folder / BAG_DIR, partial, jobs=1)
        prefix = f'{SESSIONS_DIR}/{name}'
        rows = face_rows(partial, name, prefix, meta, options)
        write_parquet(manifest_table(rows), partial / FRAMES_PARQUET)
        result = SessionResult(name, OK, len(rows), sum(r['face_found'] for r in rows),
                               notes=report.notes + report.problems)
    except StereofasError as exc:
        _remove(partial)
        result = SessionResult(name, str(exc) or type(exc).__name__)
    except BaseException:
        _remove(partial)
        raise
    _remove(dest)
    if result.ok:
        os.replace(partial, dest)
    else:
        mkdir_private(dest)
    result.wall_s, result.cpu_s = time.perf_counter() - t0, time.thread_time() - c0
    _write_record(dest, {
        'session': name, 'source': str(folder.resolve()), 'status': result.status,
        'frames': result.frames, 'face_frames': result.face_frames, 'notes': result.notes,
        'fingerprint': fingerprint, 'options': options.to_dict(),
        'time': datetime.now(timezone.utc).isoformat(), 'wall_s': round(result.wall_s, 3),
        'cpu_s': round(result.cpu_s, 3)})
    return result
