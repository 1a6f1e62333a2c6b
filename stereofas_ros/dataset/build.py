"""``stereofas dataset build``: every session under a root into one data set, one task per
session on Dask (see ``cluster``), then the manifest."""

from __future__ import annotations

import csv
import io
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import pyarrow as pa
import yaml

import stereofas_ros
from stereofas_ros.contract import FILE_MODE
from stereofas_ros.dataset.cluster import dask_client, run_tasks
from stereofas_ros.dataset.layout import (
    DATASET_YAML,
    FRAMES_PARQUET,
    MANIFEST_CSV,
    MANIFEST_PARQUET,
    SESSIONS_CSV,
    find_sessions,
)
from stereofas_ros.dataset.manifest import (
    MANIFEST_SCHEMA,
    quality_filter,
    read_parquet,
    sort_manifest,
    write_csv,
    write_parquet,
)
from stereofas_ros.dataset.options import BuildOptions
from stereofas_ros.dataset.session_task import (
    SessionResult,
    build_session,
    session_output,
)
from stereofas_ros.errors import StereofasError
from stereofas_ros.files import atomic_write_text, makedirs_private

SESSION_COLUMNS = ('session', 'status', 'frames', 'face_frames', 'kept_frames', 'reused',
                   'wall_s', 'cpu_s')

Progress = Callable[[SessionResult], None]


@dataclass
class BuildSummary:
    """What a build did: a result per session found, the frames in the manifest, the
    frames --min-quality dropped, the outputs."""

    results: list[SessionResult] = field(default_factory=list)
    frames: int = 0
    dropped: int = 0
    wall_s: float = 0.0
    outputs: list[Path] = field(default_factory=list)

    @property
    def failed(self) -> list[SessionResult]:
        return [r for r in self.results if not r.ok]

    @property
    def built(self) -> int:
        return sum(r.ok and not r.reused for r in self.results)

    @property
    def reused(self) -> int:
        return sum(r.reused for r in self.results)


def build_dataset(sessions_root: str | os.PathLike[str], out: str | os.PathLike[str], *,
                  scheduler: str | None = None, workers: int = 2, force: bool = False,
                  options: BuildOptions | None = None,
                  min_quality: Mapping[str, float] | None = None,
                  progress: Progress | None = None) -> BuildSummary:
    """Every session folder under ``sessions_root`` into the data set ``out`` (layout in
    ``dataset.layout``): one task per session on the Dask scheduler ``scheduler``, else on
    a LocalCluster of ``workers`` processes, else (``workers=1``) here. A session whose
    output records the same input hashes is reused (``force`` redoes it); a session that
    fails is reported in sessions.csv and the others go on. ``min_quality`` (figure ->
    lowest value) leaves frames out of the manifest."""
    t0 = time.perf_counter()
    options = options or BuildOptions()
    keep = quality_filter(min_quality or {})
    if workers < 1:
        raise StereofasError(f'expected --workers >= 1, got {workers}')
    found = find_sessions(sessions_root)
    if not found:
        raise StereofasError(f'expected session folders (bag/ and session.yaml) under'
                             f' {sessions_root}, got none')
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise StereofasError(f'expected an output folder, got a file at {out_dir}')
    makedirs_private(out_dir)
    summary = BuildSummary(results=[SessionResult(name, 'not run') for name, _ in found])
    tasks = [(str(folder), name, str(out_dir), options, force) for name, folder in found]

    def done(i: int, result: SessionResult | None, error: BaseException | None) -> None:
        if result is None:
            result = SessionResult(found[i][0], f'task failed: {type(error).__name__}: {error}')
        summary.results[i] = result
        if progress is not None:
            progress(result)

    if scheduler is None and workers == 1:
        run_tasks(build_session, tasks, None, done)
    else:
        with dask_client(scheduler, workers) as client:
            run_tasks(build_session, tasks, client, done)
    table = _manifest(out_dir, summary, keep)
    summary.frames = table.num_rows
    summary.outputs += [write_csv(table, out_dir / MANIFEST_CSV),
                        write_parquet(table, out_dir / MANIFEST_PARQUET),
                        _write_sessions_csv(out_dir / SESSIONS_CSV, summary, table)]
    summary.wall_s = time.perf_counter() - t0
    summary.outputs.append(_write_dataset_yaml(out_dir, sessions_root, options,
                                               min_quality or {}, summary))
    return summary


def _manifest(out: Path, summary: BuildSummary, keep: Callable[[Any], bool]) -> pa.Table:
    tables = [read_parquet(session_output(out, r.session) / FRAMES_PARQUET)
              for r in summary.results if r.ok]
    table = pa.concat_tables(tables) if tables else MANIFEST_SCHEMA.empty_table()
    rows = table.to_pylist()
    kept = [r for r in rows if keep(r)]
    summary.dropped = len(rows) - len(kept)
    return sort_manifest(pa.Table.from_pylist(kept, schema=MANIFEST_SCHEMA))


def _write_sessions_csv(path: Path, summary: BuildSummary, table: pa.Table) -> Path:
    kept: dict[str, int] = {}
    for name in table.column('session').to_pylist():
        kept[name] = kept.get(name, 0) + 1
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SESSION_COLUMNS, lineterminator='\n')
    w.writeheader()
    for r in sorted(summary.results, key=lambda r: r.session):
        w.writerow({'session': r.session, 'status': r.status, 'frames': r.frames,
                    'face_frames': r.face_frames, 'kept_frames': kept.get(r.session, 0),
                    'reused': r.reused, 'wall_s': f'{r.wall_s:.3f}',
                    'cpu_s': f'{r.cpu_s:.3f}'})
    return atomic_write_text(path, buf.getvalue(), mode=FILE_MODE, backup=False)


def _write_dataset_yaml(out: Path, root: str | os.PathLike[str], options: BuildOptions,
                        min_quality: Mapping[str, float], summary: BuildSummary) -> Path:
    doc = {
        'tool': 'stereofas dataset build',
        'package_version': stereofas_ros.__version__,
        'time': datetime.now(timezone.utc).isoformat(),
        'sessions_root': str(Path(root).resolve()),
        'options': options.to_dict(),
        'min_quality': dict(min_quality),
        'sessions': {'found': len(summary.results), 'built': summary.built,
                     'reused': summary.reused, 'failed': len(summary.failed)},
        'frames': summary.frames, 'dropped_by_min_quality': summary.dropped,
        'wall_s': round(summary.wall_s, 3),
        'stage_parameters': "each session's own: sessions/<session>/session.yaml, pipeline",
    }
    return atomic_write_text(out / DATASET_YAML, yaml.safe_dump(doc, sort_keys=False),
                             mode=FILE_MODE, backup=False)
