"""`stereofas process` benchmark: real-time factor on a 10 s, 30 fps synthetic session.

    python bench/bench_process.py [--seconds 10] [--fps 30] [--repeats 3] [--jobs 1 2]
                                  [--out bench/results/process.json]

A session (640x480 RGB, 640x400 IR and speckle, a live face at 0.5 m: the paper's streams) is
recorded from the synthetic camera straight into a bag, as the recorder leaves it. Then
``process_bag`` (what the command runs) is timed end to end for each --jobs value, every
repeat, interleaved: open, worker start-up, depth + D2C of every frame, writing the new bag
and the session files. The real-time factor is session duration / processing wall time
(target >= 2 with both cores); the table shows the median over repeats and the best. For
reference, the per-frame cost of the work itself (decode, depth, D2C, encode) in one process.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stereofas_ros.offline import (
    FrameProcessor,
    iter_frames,
    open_bag,
    process_bag,
    read_extrinsics_topic,
    record_synthetic_session,
    resolve_calibration,
)
from stereofas_ros.sources import SyntheticConfig


def per_frame_ms(bag: Path, frames: int = 30) -> dict[str, float]:
    """Median cost of one frame's work in one process (no I/O but decoding/encoding)."""
    opened = open_bag(bag)
    try:
        cal = resolve_calibration(opened.session.folder, None,
                                  read_extrinsics_topic(opened.bag, opened.topics))
        proc = FrameProcessor(cal)
        work = []
        for f in iter_frames(opened, include_derived=False):
            t0 = time.perf_counter()
            proc.run(f, 'bag')
            work.append((time.perf_counter() - t0) * 1e3)
            if len(work) >= frames:
                break
    finally:
        opened.close()
    return {'median_ms': statistics.median(work[1:]), 'first_ms': work[0]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--fps', type=float, default=30.0)
    ap.add_argument('--repeats', type=int, default=3)
    ap.add_argument('--jobs', type=int, nargs='+', default=[1, 2])
    ap.add_argument('--tmp', help='work folder (default: a temporary one, removed)')
    ap.add_argument('--out', default=str(Path(__file__).parent / 'results' / 'process.json'))
    args = ap.parse_args()

    tmp = Path(args.tmp or tempfile.mkdtemp(prefix='stereofas_bench_process_'))
    frames = int(round(args.seconds * args.fps))
    try:
        t0 = time.perf_counter()
        bag = record_synthetic_session(tmp / 'session', frames, fps=args.fps,
                                       config=SyntheticConfig(fps=args.fps))
        record_s = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in bag.iterdir())
        print(f'session: {frames} frames ({args.seconds:g} s at {args.fps:g} fps),'
              f' {size / 1e6:.0f} MB, rendered in {record_s:.1f} s', flush=True)
        work = per_frame_ms(bag)
        print(f'work per frame in one process: {work["median_ms"]:.1f} ms (median)',
              flush=True)
        load_start = os.getloadavg()
        runs: dict[int, list[dict]] = {j: [] for j in args.jobs}
        for r in range(args.repeats):
            for jobs in args.jobs:
                out = tmp / f'out_{jobs}_{r}' / 'bag'
                report = process_bag(bag, out, jobs=jobs)
                out_size = sum(f.stat().st_size for f in out.iterdir())
                runs[jobs].append({'wall_s': report.wall_s, 'duration_s': report.duration_s,
                                   'realtime_factor': report.realtime_factor,
                                   'frames': report.frames,
                                   'aligned_frames': report.aligned_frames,
                                   'out_mb': out_size / 1e6})
                print(f'repeat {r + 1}, --jobs {jobs}: {report.frames} frames in'
                      f' {report.wall_s:.2f} s = {report.realtime_factor:.2f}x real time',
                      flush=True)
                assert report.aligned_frames == frames, report
                shutil.rmtree(out.parent)
        summary = {}
        for jobs, rs in runs.items():
            rtf = [x['realtime_factor'] for x in rs]
            summary[str(jobs)] = {
                'realtime_factor_median': statistics.median(rtf),
                'realtime_factor_best': max(rtf),
                'wall_s_median': statistics.median(x['wall_s'] for x in rs),
                'fps_median': frames / statistics.median(x['wall_s'] for x in rs),
                'runs': rs,
            }
        result = {
            'meta': {'python': platform.python_version(), 'numpy': np.__version__,
                     'opencv': cv2.__version__, 'cpus': os.cpu_count(),
                     'machine': platform.machine(), 'load_average_start': load_start,
                     'load_average_end': os.getloadavg()},
            'session': {'frames': frames, 'fps': args.fps, 'seconds': args.seconds,
                        'rgb': [640, 480], 'ir': [640, 400], 'bag_mb': size / 1e6},
            'work_per_frame_one_process_ms': work,
            'target_realtime_factor': 2.0,
            'jobs': summary,
        }
        print(f'\n{"jobs":>4} {"x real time (median)":>21} {"best":>6} {"fps":>6}')
        for jobs, s in summary.items():
            print(f'{jobs:>4} {s["realtime_factor_median"]:>21.2f}'
                  f' {s["realtime_factor_best"]:>6.2f} {s["fps_median"]:>6.1f}')
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=2) + '\n')
        print(f'wrote {args.out}')
    finally:
        if not args.tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
