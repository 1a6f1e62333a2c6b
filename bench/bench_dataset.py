"""`stereofas dataset build` benchmark: sessions per minute on 1 and 2 workers against the
single-bag `process` + `export` path, and what Dask costs.

    python bench/bench_dataset.py [--sessions 4] [--seconds 1] [--workers 1 2]
                                  [--out bench/results/dataset.json]

A root of --sessions synthetic sessions (640x480 RGB, 640x400 IR and speckle, 30 fps, a live
face, --seconds each; subjects and materials vary as in a campaign) is recorded first. Then,
timed end to end:

- baseline: for each session `process_bag(jobs=2)` (depth + D2C into a new bag, the
  shared-memory frame pool on both cores), then `export_bag` of that bag (its aligned topics:
  no recompute), one session after another: what a user scripted before `dataset build`;
- `build_dataset(workers=1)`: in this process, no Dask;
- `build_dataset(workers=N)` for N > 1: a LocalCluster of N processes, one task per session,
  its start-up included (reported apart too).

Both dataset paths do more than the baseline per frame: face detection (every 5th frame),
quality figures and three crops. Also measured: the round trip of a frame-sized payload
(1.4 MB each way) through Dask, the reason why the frames of one bag stay on the
shared-memory pool and Dask gets whole sessions.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stereofas_ros.dataset import build_dataset, dask_client
from stereofas_ros.offline import export_bag, process_bag, record_synthetic_session
from stereofas_ros.session import SessionMetadata
from stereofas_ros.sources import Material, SyntheticConfig

MATERIALS = ('live', 'print', 'replay', 'silicone_mask', 'resin_mask')


def echo(payload: dict[str, bytes]) -> dict[str, bytes]:
    return dict(payload)


def dask_round_trip_ms(n: int = 40) -> dict[str, float]:
    """Mean wall per frame-sized task (1.4 MB in, 1.4 MB out) on a 2-worker LocalCluster."""
    frame = {'rgb': os.urandom(921_600), 'ir': os.urandom(256_000),
             'speckle': os.urandom(256_000)}
    t0 = time.perf_counter()
    with dask_client(None, 2) as client:
        start_s = time.perf_counter() - t0
        client.submit(echo, {'x': b'1'}, pure=False).result()
        t = time.perf_counter()
        for fut in [client.submit(echo, frame, pure=False) for _ in range(n)]:
            fut.result()
        per = (time.perf_counter() - t) / n * 1e3
    return {'cluster_start_s': start_s, 'frame_round_trip_ms': per}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--sessions', type=int, default=4)
    ap.add_argument('--seconds', type=float, default=1.0)
    ap.add_argument('--workers', type=int, nargs='+', default=[1, 2])
    ap.add_argument('--tmp', help='work folder (default: a temporary one, removed)')
    ap.add_argument('--out', default=str(Path(__file__).parent / 'results' / 'dataset.json'))
    args = ap.parse_args()
    tmp = Path(args.tmp or tempfile.mkdtemp(prefix='stereofas_bench_dataset_'))
    frames = int(round(args.seconds * 30))
    try:
        root = tmp / 'root'
        t0 = time.perf_counter()
        for i in range(args.sessions):
            mat = MATERIALS[i % len(MATERIALS)]
            meta = SessionMetadata.create(subject_id=f's{i // 2:02d}', attack_type=mat,
                                          distance_m=0.5)
            record_synthetic_session(root / f'session_{i:02d}', frames, metadata=meta,
                                     config=SyntheticConfig(material=Material(mat)))
        print(f'{args.sessions} sessions of {frames} frames recorded in'
              f' {time.perf_counter() - t0:.1f} s', flush=True)
        load_start = os.getloadavg()
        results: dict[str, dict] = {}

        t, c = time.perf_counter(), time.process_time()
        for i in range(args.sessions):
            name = f'session_{i:02d}'
            processed = tmp / 'baseline' / name / 'bag'
            process_bag(root / name / 'bag', processed, jobs=2)
            export_bag(processed, tmp / 'baseline_export' / name, jobs=2)
        wall = time.perf_counter() - t
        results['process+export (jobs 2)'] = {
            'wall_s': wall, 'sessions_per_min': args.sessions / wall * 60,
            'main_process_cpu_s_mean': (time.process_time() - c) / args.sessions}
        print(f'process + export, one bag after another: {wall:.1f} s', flush=True)

        for n in args.workers:
            t = time.perf_counter()
            summary = build_dataset(root, tmp / f'dataset_{n}', workers=n)
            wall = time.perf_counter() - t
            assert not summary.failed, summary.failed
            task_s = sum(r.wall_s for r in summary.results) / args.sessions
            cpu_s = sum(r.cpu_s for r in summary.results) / args.sessions
            results[f'dataset build --workers {n}'] = {
                'wall_s': wall, 'sessions_per_min': args.sessions / wall * 60,
                'task_wall_s_mean': task_s, 'task_cpu_s_mean': cpu_s,
                'frames': summary.frames}
            print(f'dataset build --workers {n}: {wall:.1f} s; a session task: {task_s:.1f} s'
                  f' wall, {cpu_s:.1f} s CPU of its thread', flush=True)
        dask = dask_round_trip_ms()
        print(f'LocalCluster(2) start {dask["cluster_start_s"]:.1f} s; a 1.4 MB frame there'
              f' and back through Dask: {dask["frame_round_trip_ms"]:.1f} ms', flush=True)
        result = {
            'meta': {'python': platform.python_version(), 'cpus': os.cpu_count(),
                     'machine': platform.machine(), 'load_average_start': load_start,
                     'load_average_end': os.getloadavg()},
            'sessions': args.sessions, 'frames_per_session': frames,
            'runs': results, 'dask': dask,
        }
        print(f'\n{"path":<34} {"wall s":>7} {"sessions/min":>13}')
        for k, v in results.items():
            print(f'{k:<34} {v["wall_s"]:>7.1f} {v["sessions_per_min"]:>13.1f}')
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=2) + '\n')
        print(f'wrote {args.out}')
    finally:
        if not args.tmp:
            shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
