"""``stereofas process``: depth and D2C for every frame of a recorded session into a new
session (bag, session.yaml, calibration)."""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Mapping
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from stereofas_ros.bag import BagWriter, make_qos
from stereofas_ros.contract import (
    ALIGNED_TOPICS,
    DEPTH_TOPICS,
    POINTS_TOPIC,
    topic_type,
)
from stereofas_ros.errors import BagError
from stereofas_ros.offline.calibration import (
    read_extrinsics_topic,
    resolve_calibration,
    write_calibration,
)
from stereofas_ros.offline.frame_processor import FrameResult
from stereofas_ros.offline.frames import FrameGrouper
from stereofas_ros.offline.params import choose_params
from stereofas_ros.offline.pool import FramePool, warm_up_workers
from stereofas_ros.offline.reading import OpenedBag, open_bag, push_message
from stereofas_ros.offline.report import Progress, Report
from stereofas_ros.session import (
    SessionInfo,
    SessionWriter,
)


def process_bag(in_bag: str | os.PathLike[str], out_bag: str | os.PathLike[str], *,
                calibration_dir: str | os.PathLike[str] | None = None,
                params_file: str | os.PathLike[str] | None = None, jobs: int = 2,
                namespace: str | None = None, progress: Progress | None = None) -> Report:
    """Depth and D2C for every frame of ``in_bag`` into the new bag ``out_bag``.

    Raw topics are copied as they are (same bytes, times, QoS, definitions); depth/* (when
    the bag has speckle images) and aligned/* are replaced by the computed ones, with the
    input stamps and the nodes' names, types, encodings and frames (aligned/points is left
    out). Computed messages get the bag time of their frame's last input message, so the
    file stays in time order. The stage parameters are the ones the session recorded live
    (``params_file`` overrides; see ``offline.params``). The session metadata goes into the
    custom data and a session.yaml beside ``out_bag``, the calibration used into
    ``calibration/`` beside it. ``out_bag`` is never overwritten; a failed run removes what
    it wrote.
    """
    t0 = time.perf_counter()
    out = Path(out_bag)
    opened = open_bag(in_bag, namespace)
    warm_up_workers(jobs)
    writer = None
    try:
        session = opened.session
        params, params_source, params_notes = choose_params(session, params_file)
        writer = SessionWriter.beside_bag(out, session.metadata)
        bag_ext = read_extrinsics_topic(opened.bag, opened.topics)
        cal = resolve_calibration(session.folder, calibration_dir, bag_ext)
        report = Report(notes=session.notes + cal.notes + params_notes,
                        calibration=cal.source, params=params_source)
        recompute_depth = 'speckle/image_raw' in opened.topics
        if POINTS_TOPIC in opened.topics:
            report.notes.append(f'{POINTS_TOPIC} is not copied (it would hold the old'
                                ' alignment) nor recomputed: the aligned depth and RGB give it')
        derived = set(ALIGNED_TOPICS) | {POINTS_TOPIC}
        if recompute_depth:
            derived |= set(DEPTH_TOPICS)
        rel_of = {v: k for k, v in opened.topics.items()}
        frame_rels = [r for r in opened.frame_topics(include_derived=not recompute_depth)
                      if r not in ALIGNED_TOPICS]
        conns = _connections(opened)
        bag = writer.open_bag(background=False)
        with bag, FramePool(cal, 'bag', jobs, params=params) as pool:
            for key, value in session.custom_data.items():
                bag.set_custom_data(key, value)
            for name, conn in conns.items():
                if rel_of.get(name) in derived:
                    continue
                msgdef = getattr(conn.msgdef, 'data', '') or None
                bag.add_topic(name, conn.msgtype, list(conn.ext.offered_qos_profiles),
                              msgdef=msgdef, rihs01=(conn.digest or None) if msgdef else None)
            ns = _namespace(opened.topics)
            for rel in (*DEPTH_TOPICS, *ALIGNED_TOPICS) if recompute_depth else ALIGNED_TOPICS:
                bag.add_topic(f'{ns}/{rel}', topic_type(rel), [make_qos('reliable')])
            _run_process(opened, bag, pool, frame_rels, derived, report, progress, ns)
        report.outputs.append(out)
        write_calibration(cal, writer)
        if session.metadata is None:
            report.notes.append('the bag has no session metadata: no session.yaml written')
        writer.update(**_kept_sections(session))
        writer.set_pipeline(params.to_dict(), params_source)
        writer.update(processed={
            'tool': 'stereofas process',
            'time': datetime.now(timezone.utc),
            'source_bag': str(Path(in_bag).resolve()),
            'calibration_source': cal.source,
            'params_source': params_source,
            'frames': report.frames,
            'depth_frames': report.depth_frames,
            'aligned_frames': report.aligned_frames,
            **({'skipped': opened.bag.problems} if opened.bag.problems else {}),
        })
        report.notes += opened.bag.problems  # chunks that failed their CRC, skipped
        written = writer.finish(_topics(session, bag), stopped=False)
        if written is not None:
            report.outputs.append(written)
        report.finish(t0)
        return report
    except BaseException:
        if writer is not None:
            writer.abort()  # only what this run created
        raise
    finally:
        opened.close()


def _namespace(topics: Mapping[str, str]) -> str:
    rel, full = next(iter(topics.items()))
    return full[:-len(rel) - 1]


def _connections(opened: OpenedBag) -> dict[str, Any]:
    """topic -> the input's rosbags Connection (definition, hash, QoS), first one per topic."""
    from rosbags.rosbag2 import Reader

    try:
        with Reader(opened.path) as reader:
            out: dict[str, Any] = {}
            for c in reader.connections:
                out.setdefault(c.topic, c)
            return out
    except Exception as exc:  # noqa: BLE001 - reader errors of a damaged file
        raise BagError(f'expected a readable rosbag2 at {opened.path}, got: {exc}') from None


def _run_process(opened: OpenedBag, writer: BagWriter, pool: FramePool, frame_rels: list[str],
                 derived: set[str], report: Report, progress: Progress | None,
                 ns: str) -> None:
    """Copy raw messages and write computed ones, in (nearly) time order: a raw message is
    written once no frame that may still produce an earlier output is outstanding."""
    rel_of = {v: k for k, v in opened.topics.items()}
    grouper = FrameGrouper(frame_rels)
    raw_queue: deque[tuple[str, int, bytes]] = deque()
    last_out = 0
    total = opened.expected_frames()

    def write_raw(until: int | None) -> None:
        while raw_queue and (until is None or raw_queue[0][1] <= until):
            writer.write(*raw_queue.popleft())

    def write_results(results: list[FrameResult]) -> None:
        nonlocal last_out
        for res in results:
            log = max(res.log_ns, last_out)
            write_raw(log)
            for rel, data in res.messages.items():
                writer.write(f'{ns}/{rel}', log, data)
            last_out = log
            report.add(res)
            if progress is not None:
                progress(report.frames, max(total, report.frames))

    def horizon() -> int | None:
        bounds = [f.log_ns for f in pool.pending]
        g = grouper.pending_log_ns
        if g is not None:
            bounds.append(g)
        return min(bounds) if bounds else None

    for name, log_ns, raw in opened.bag.messages():
        rel = rel_of.get(name)
        if rel in derived:
            continue
        raw_queue.append((name, log_ns, raw))
        if rel in grouper.expected:
            for frame in push_message(grouper, rel, log_ns, raw, opened.path):
                write_results(pool.submit(frame))
        write_raw(horizon())
    for frame in grouper.flush():
        write_results(pool.submit(frame))
    write_results(pool.drain())
    write_raw(None)
    if grouper.late:
        report.notes.append(f'{grouper.late} message(s) not grouped into frames (a stamp seen'
                            ' twice or out of order); copied as they are')


def _kept_sections(session: SessionInfo) -> dict[str, Any]:
    """The recorded session.yaml sections a processed session keeps (not what it rewrites)."""
    return {k: v for k, v in session.extra.items()
            if k not in ('bag', 'topics', 'calibration', 'pipeline', 'processed')}


def _topics(session: SessionInfo, bag: BagWriter) -> dict[str, Any]:
    """session.yaml ``topics`` of the new bag; a topic copied whole keeps its recorded drops."""
    recorded = session.extra.get('topics')
    old_topics = recorded if isinstance(recorded, dict) else {}
    topics = {}
    for t, s in bag.stats.items():
        rec = {'type': s.msgtype, 'count': s.count, 'first_ns': s.first_ns,
               'last_ns': s.last_ns}
        old = old_topics.get(t)
        if isinstance(old, dict) and 'dropped' in old and old.get('count') == s.count:
            rec['dropped'] = old['dropped']
        topics[t] = rec
    return topics
