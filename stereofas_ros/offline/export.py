"""``stereofas export``: a data-set folder (PNG per frame and modality, index.csv) from a
session bag."""

from __future__ import annotations

import csv
import os
import shutil
import time
from collections.abc import Iterable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from stereofas_ros.contract import (
    CALIBRATION_DIR,
    FILE_MODE,
)
from stereofas_ros.errors import StereofasError
from stereofas_ros.files import atomic_write_bytes
from stereofas_ros.offline.calibration import (
    read_extrinsics_topic,
    resolve_calibration,
    write_calibration,
)
from stereofas_ros.offline.frame_processor import EXPORT_IMAGES, EXPORT_RAW_IMAGES, FrameResult
from stereofas_ros.offline.params import choose_params
from stereofas_ros.offline.pool import FramePool, warm_up_workers
from stereofas_ros.offline.reading import iter_frames, open_bag
from stereofas_ros.offline.report import Progress, Report
from stereofas_ros.session import (
    SessionWriter,
)

INDEX_COLUMNS = ('frame', 'stamp_ns', 'subject_id', 'attack_type', 'pai_id', 'rgb', 'ir',
                 'depth', 'rgbi', 'aligned')


def write_private(path: Path, data: bytes, overwrite: bool) -> None:
    """Write a 0600 file: a new one (``O_EXCL | O_NOFOLLOW``: never an existing file, never
    through a symlink), or with ``overwrite`` atomically replacing a regular file (a symlink
    refused); a failed write leaves no partial file."""
    if overwrite:
        atomic_write_bytes(path, data, mode=FILE_MODE, backup=False)
        return
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, 'wb') as f:
            fd = -1
            f.write(data)
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    finally:
        if fd >= 0:
            os.close(fd)


def frame_file_name(index: int, stamp_ns: int) -> str:
    """``000012_1765516812400000000.png``: frame index (sorts), then the capture stamp."""
    return f'{index:06d}_{stamp_ns}.png'


def export_bag(bag_path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
               force: bool = False, calibration_dir: str | os.PathLike[str] | None = None,
               params_file: str | os.PathLike[str] | None = None,
               recompute: bool = False, raw: bool = False, jobs: int = 2,
               namespace: str | None = None, progress: Progress | None = None) -> Report:
    """A data-set folder from a session bag (see ``stereofas export --help``).

    Per frame: ``rgb/`` (8-bit RGB), ``ir/`` (the 960 nm IR registered to the RGB camera,
    8 or 16 bit as recorded), ``depth/`` (16-bit mm registered to the RGB camera, 0 =
    invalid), ``rgbi/`` (8-bit R, G, B + IR960 in alpha); ``raw`` adds ``ir_raw/``,
    ``speckle_raw/``, ``depth_raw/`` in the IR camera's frame. The bag's aligned topics are
    used where recorded (unless ``recompute``, ``calibration_dir`` or ``params_file``), else
    computed with the session's recorded stage parameters (``params_file`` overrides).
    ``index.csv`` lists the frames; ``session.yaml`` and ``calibration/`` come along.
    Folders are 0700, files 0600 (biometric data).
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise StereofasError(f'expected an output folder, got a file at {out}')
    if out.is_dir() and any(out.iterdir()) and not force:
        raise StereofasError(f'expected an empty or new output folder, got {out} with files'
                             ' in it (--force writes into it, replacing files of the same'
                             ' names)')
    opened = open_bag(bag_path, namespace)
    warm_up_workers(jobs)
    try:
        session = opened.session
        recompute = recompute or calibration_dir is not None or params_file is not None
        params, params_source, params_notes = choose_params(session, params_file)
        bag_ext = read_extrinsics_topic(opened.bag, opened.topics)
        cal = resolve_calibration(session.folder, calibration_dir, bag_ext)
        report = Report(notes=session.notes + cal.notes + params_notes,
                        calibration=cal.source, params=params_source)
        names = EXPORT_IMAGES + (EXPORT_RAW_IMAGES if raw else ())
        meta = session.metadata
        writer = SessionWriter.in_folder(out, meta, subfolders=names)
        ident = {'subject_id': meta.subject_id if meta else '',
                 'attack_type': meta.attack_type.value if meta else '',
                 'pai_id': meta.pai_id if meta else ''}
        rows = []
        total = opened.expected_frames()

        def take(results: list[FrameResult]) -> None:
            for res in results:
                fname = frame_file_name(res.index, res.stamp_ns)
                paths = {}
                for name, data in res.png.items():
                    write_private(out / name / fname, data, force)
                    paths[name] = f'{name}/{fname}'
                rows.append({'frame': res.index, 'stamp_ns': res.stamp_ns, **ident,
                             **{k: paths.get(k, '') for k in EXPORT_IMAGES},
                             'aligned': res.aligned_source or 'none',
                             **{k: paths.get(k, '') for k in names[len(EXPORT_IMAGES):]}})
                report.add(res)
                if progress is not None:
                    progress(report.frames, max(total, report.frames))

        with FramePool(cal, 'export', jobs, recompute=recompute, raw_exports=raw,
                       params=params) as pool:
            for frame in iter_frames(opened, include_derived=True):
                take(pool.submit(frame))
            take(pool.drain())
        columns = list(INDEX_COLUMNS) + list(names[len(EXPORT_IMAGES):])
        text = _csv_text(columns, rows)
        write_private(out / 'index.csv', text.encode('utf-8'), force)
        report.outputs.append(out / 'index.csv')
        cal_out = out / CALIBRATION_DIR
        if cal_out.is_dir() and force:
            shutil.rmtree(cal_out)
        write_calibration(cal, writer)
        writer.update(**{k: v for k, v in session.extra.items() if k != 'calibration'})
        writer.set_pipeline(params.to_dict(), params_source)
        writer.update(export={'tool': 'stereofas export', 'time': datetime.now(timezone.utc),
                              'source_bag': str(Path(bag_path).resolve()),
                              'frames': report.frames,
                              'aligned': 'computed' if recompute else
                              'recorded where the bag has it, else computed',
                              'calibration_source': cal.source,
                              'params_source': params_source,
                              **({'skipped': opened.bag.problems} if opened.bag.problems
                                 else {})})
        report.notes += opened.bag.problems  # chunks that failed their CRC, skipped
        written = writer.finish(stopped=False)
        if written is not None:
            report.outputs.append(written)
        else:
            report.notes.append('the bag has no session metadata: no session.yaml written')
        report.finish(t0)
        return report
    finally:
        opened.close()


def _csv_text(columns: list[str], rows: Iterable[dict[str, Any]]) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator='\n')
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()
