"""Live acquisition benchmark: the one-process acquisition and the separate-node graph, one
after the other in the same run, each recording a session while an external raw subscriber
(a viewer) takes rgb, depth, aligned/rgbi and aligned/depth.

    python bench/bench_live.py [--seconds 60] [--graphs one-process separate]
                               [--ir 640x400 --rgb 640x480] [--fps 30] [--loop-frames 60]
                               [--params-file config/sensor_1280x800.yaml] [--param K=V]
                               [--soak 600 [--session-seconds 60]] [--no-record]
                               [--out bench/results/live.json]

Figures per graph: the rate of every stream in the bag against the set fps, the drops the
recording counted, stamp-to-receive latency at the viewer (p50/p95/p99), the CPU of every
project process together (cores), and with --soak: RSS and open fds (of each process with its
stage processes) sampled every 10 s (growth after the first minute) and the machine's page
cache (a recording drops its pages after each fsync: the cache stays flat). The synthetic
source plays a pre-rendered loop (synthetic.loop_frames), so the figures show what the
pipeline costs with a real sensor. A soak with recording records ~80 GB in 10 minutes:
``--session-seconds`` records it as sessions one after another (each deleted once read), as an
operator records short sessions; RSS and fds are then sampled across the stops and starts.
Targets (issue 10, 2 cores): >= 29.7 fps on every stream, 0 drops, aligned latency p95 < 40 ms
and p99 < 60 ms, <= 1.2 cores; 1280x800: >= 15 fps, p95 < 100 ms.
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
from types import SimpleNamespace

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stereofas_ros.bag import read_bag_summary  # noqa: E402
from stereofas_ros.cli.demo import PROBED, demo_environment, start_graph  # noqa: E402
from stereofas_ros.session import read_session_yaml  # noqa: E402


def page_cache_mb() -> tuple[float, float]:
    """The machine's page cache and its dirty part (MB), from /proc/meminfo."""
    with open('/proc/meminfo') as f:
        kb = {k: int(v.split()[0]) for k, v in (line.split(':', 1) for line in f)}
    return round(kb['Cached'] / 1024, 1), round(kb['Dirty'] / 1024, 1)


def rss_fds(pid: int) -> tuple[int, int]:
    """RSS (bytes) and open fds of a process with its children (the stage processes)."""
    from stereofas_ros.ros.probe import child_pids

    with open(f'/proc/{pid}/status') as f:
        rss = next(int(line.split()[1]) for line in f if line.startswith('VmRSS:'))
    own = rss * 1024, len(os.listdir(f'/proc/{pid}/fd'))
    children = [rss_fds(c) for c in child_pids(pid)]
    return own[0] + sum(c[0] for c in children), own[1] + sum(c[1] for c in children)


class Sessions:
    """The recording of a run: one session, or with ``session_seconds`` one after another
    (what an operator records: short sessions), each read and deleted once stopped, so that
    a long soak records without filling the disk. Per topic: messages and drops summed over
    the sessions, the rate the slowest session had."""

    def __init__(self, node, record: bool, session_seconds: float = 0.0) -> None:
        self.node, self.session_seconds = node, session_seconds
        self.streams: dict[str, dict] = {}
        self.messages = self.count = 0
        self.folder: Path | None = None
        if record:
            self.start()

    def start(self) -> None:
        from stereofas_ros.ros.client import trigger

        ok, msg = trigger(self.node, '/camera/recorder/start', timeout=30.0)
        assert ok, msg
        self.folder, self.started = Path(msg.rsplit(' ', 1)[-1]), time.monotonic()

    def rotate_when_due(self) -> None:
        if (self.folder is not None and self.session_seconds
                and time.monotonic() - self.started >= self.session_seconds):
            self.stop(delete=True)
            self.start()

    def stop(self, delete: bool = False) -> None:
        from stereofas_ros.ros.client import trigger

        if self.folder is None:
            return
        ok, msg = trigger(self.node, '/camera/recorder/stop', timeout=60.0)
        assert ok, msg
        self.messages += read_bag_summary(self.folder / 'bag')['message_count']
        _, extra = read_session_yaml(self.folder)
        for topic, rec in extra['topics'].items():
            n, first, last = rec['count'], rec.get('first_ns'), rec.get('last_ns')
            rate = (n - 1) / ((last - first) / 1e9) if n > 1 and first and last > first \
                else 0.0
            s = self.streams.setdefault(topic, {'count': 0, 'fps': rate, 'dropped': 0})
            s['count'] += n
            s['dropped'] += rec.get('dropped', 0)
            s['fps'] = round(min(s['fps'], rate), 2)
        self.count += 1
        if delete:
            shutil.rmtree(self.folder)
        self.folder = None


def run_graph(graph: str, args, params: dict, env: dict[str, str], out: Path) -> dict:
    """One graph with these source / node ``params``: its figures."""
    import rclpy
    from rclpy.node import Node

    from stereofas_ros.ros.client import spin_for
    from stereofas_ros.ros.probe import CpuMeter, LatencyProbe

    opts = SimpleNamespace(material='live', loop_frames=args.loop_frames, out=str(out),
                           subject=f'bench-{graph}', separate=graph == 'separate')
    logs = out / f'logs-{graph}'
    logs.mkdir(parents=True)
    rclpy.init()
    node = Node('bench_live')
    procs = []
    try:
        procs = start_graph(opts, env, logs, node, extra=params)
        probe = LatencyProbe(node, PROBED)
        assert probe.wait_flowing(node, 300.0), f'no output from {graph} (logs in {logs})'
        spin_for(node, args.warm_up)
        sessions = Sessions(node, not args.no_record, args.session_seconds)
        cpu = CpuMeter({p.name: p.proc.pid for p in procs})
        cpu.start()
        probe.start()
        samples = []
        t0 = time.monotonic()
        seconds = args.soak or args.seconds
        while time.monotonic() - t0 < seconds:
            spin_for(node, min(10.0, seconds - (time.monotonic() - t0)))
            samples.append({'t_s': round(time.monotonic() - t0, 1),
                            'page_cache_mb': page_cache_mb(),
                            **{p.name: rss_fds(p.proc.pid) for p in procs}})
            sessions.rotate_when_due()
        latency = probe.stop()
        cores = cpu.stop()
        sessions.stop()
    finally:
        for p in reversed(procs):
            p.stop()
        node.destroy_node()
        rclpy.shutdown()
    streams = sessions.streams or {  # without a recording: what the viewer got
        t: {'count': f.count, 'fps': round(f.rate_hz, 2), 'dropped': 0}
        for t, f in latency.items()}
    result = {'graph': graph, 'seconds': seconds, 'streams': streams,
              'latency_ms': {t: {k: round(v, 1) for k, v in f.latency_ms.items()}
                             for t, f in latency.items()},
              'viewer_fps': {t: round(f.rate_hz, 2) for t, f in latency.items()},
              'cores': {n: round(c, 3) for n, c in cores.items()},
              'cores_total': round(sum(cores.values()), 3),
              'bag_messages': sessions.messages, 'sessions': sessions.count}
    if args.soak and len(samples) > 7:
        first = samples[6]  # after the first minute
        last = samples[-1]
        result['soak'] = {name: {
            'rss_mb_after_1_min': round(first[name][0] / 2**20, 1),
            'rss_mb_end': round(last[name][0] / 2**20, 1),
            'rss_growth_pct': round(100.0 * (last[name][0] / first[name][0] - 1.0), 2),
            'fds_after_1_min': first[name][1], 'fds_end': last[name][1]}
            for name in first if name not in ('t_s', 'page_cache_mb')}
        cache = [s['page_cache_mb'] for s in samples]
        result['page_cache_mb'] = {  # the machine's: a recording must not fill it
            'start': cache[0][0], 'max': max(c[0] for c in cache), 'end': cache[-1][0],
            'dirty_max': max(c[1] for c in cache)}
    return result


def params_file_values(path: Path | None) -> dict:
    """The parameters of a ROS params file (``/**: ros__parameters:``), {} for none."""
    if path is None:
        return {}
    return dict(yaml.safe_load(path.read_text(encoding='utf-8'))['/**']['ros__parameters'])


def size(text: str) -> tuple[int, int]:
    w, h = text.lower().split('x')
    return int(w), int(h)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--warm-up', type=float, default=5.0)
    ap.add_argument('--graphs', nargs='+', default=['one-process', 'separate'],
                    choices=['one-process', 'separate'])
    ap.add_argument('--ir', type=size, default=(640, 400))
    ap.add_argument('--rgb', type=size, default=(640, 480))
    ap.add_argument('--fps', type=float, default=30.0)
    ap.add_argument('--loop-frames', type=int, default=60)
    ap.add_argument('--soak', type=float, default=0.0, help='seconds; RSS / fd sampling')
    ap.add_argument('--no-record', action='store_true', help='no session')
    ap.add_argument('--session-seconds', type=float, default=0.0,
                    help='record sessions of this length one after another, each deleted'
                    ' once read (a soak: 10 min of this graph in one session is ~80 GB)')
    ap.add_argument('--params-file', type=Path, help='node parameters of a ROS params file'
                    ' (e.g. config/sensor_1280x800.yaml), over --ir/--rgb/--fps')
    ap.add_argument('--param', action='append', default=[], metavar='NAME=VALUE',
                    help='another node parameter (YAML value), e.g. threads=2')
    ap.add_argument('--out', type=Path,
                    default=Path(__file__).resolve().parent / 'results' / 'live.json')
    args = ap.parse_args()
    (iw, ih), (rw, rh) = args.ir, args.rgb
    params = {'fps': float(args.fps), 'ir.width': iw, 'ir.height': ih, 'rgb.width': rw,
              'rgb.height': rh, **params_file_values(args.params_file),
              **{k: yaml.safe_load(v) for k, v in (p.split('=', 1) for p in args.param)}}
    env = demo_environment()
    os.environ.update(env)
    results = []
    with tempfile.TemporaryDirectory(prefix='bench_live_') as tmp:
        for graph in args.graphs:
            r = run_graph(graph, args, params, env, Path(tmp) / graph)
            results.append(r)
            worst = min(v['fps'] for t, v in r['streams'].items()  # not the latched ones
                        if v['count'] > max(1, r['sessions']) and t != '/diagnostics')
            drops = sum(v['dropped'] for v in r['streams'].values())
            lat = r['latency_ms'].get('/camera/aligned/rgbi/image_raw', {})
            if r['sessions'] > 1:
                print(f'{graph}: {r["sessions"]} sessions of {args.session_seconds:g} s')
            print(f'{graph}: slowest stream {worst:.2f} fps, drops {drops}, aligned rgbi'
                  f' latency p50/p95/p99 {lat.get("p50", 0):.0f}/{lat.get("p95", 0):.0f}/'
                  f'{lat.get("p99", 0):.0f} ms, CPU {r["cores_total"]:.2f} cores '
                  f'({", ".join(f"{n} {c:.2f}" for n, c in r["cores"].items())})')
            for topic, v in sorted(r['streams'].items()):
                print(f'  {topic:<34} {v["count"]:>6} {v["fps"]:>7.2f} fps {v["dropped"]:>5}'
                      ' dropped')
            if 'soak' in r:
                print('  soak: ' + json.dumps(r['soak']))
                print('  page cache (MB): ' + json.dumps(r['page_cache_mb']))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        'machine': platform.machine(), 'cpus': os.cpu_count(),
        'parameters': params, 'results': results}, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
