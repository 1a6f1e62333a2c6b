"""``stereofas demo``: the one-process acquisition (or, ``--separate``, the four nodes as
processes) records a synthetic session; rates, drops, latency and CPU are printed."""

from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path

from stereofas_ros.bag import read_bag_summary
from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.dds import apply_default_dds_profile
from stereofas_ros.ros.launch import NodeProcess
from stereofas_ros.session import read_session_yaml
from stereofas_ros.sources import Material

CAMERA_TOPICS = ['/camera/rgb/image_raw', '/camera/ir/image_raw', '/camera/speckle/image_raw']
PIPELINE = ['speckle_depth', 'd2c_aligner']  # between the driver and the recorder
PIPELINE_TOPICS = ['/camera/depth/image_raw', '/camera/aligned/depth/image_raw']
# What a viewer subscribes to (raw, best effort): the demo measures their latency.
PROBED = ['/camera/rgb/image_raw', '/camera/depth/image_raw', '/camera/aligned/rgbi/image_raw',
          '/camera/aligned/depth/image_raw']
WARM_UP_S = 2.0
START_TIMEOUT_S = 120.0  # the graph comes up (a pre-rendered loop is rendered first)


def add_parser(sub) -> None:
    p = sub.add_parser('demo', help='record a synthetic session with the one-process'
                       ' acquisition (or, --separate, the four nodes as processes) and print'
                       ' rates, drops, latency and CPU')
    p.add_argument('--seconds', type=float, default=10.0, help='recording length (s)')
    p.add_argument('--out', default='demo_sessions', help='output folder for sessions')
    p.add_argument('--material', default='live', choices=[m.value for m in Material])
    p.add_argument('--subject', default='demo', help='subject id written to the session')
    p.add_argument('--separate', action='store_true',
                   help='camera_driver, speckle_depth, d2c_aligner and session_recorder as'
                   ' separate processes (default: the one-process acquisition)')
    p.add_argument('--loop-frames', type=int, default=60,
                   help='synthetic frames rendered once and played in a loop (0: render every'
                   ' frame, which costs the CPU a real sensor would not)')
    p.set_defaults(func=run)


def demo_environment() -> dict[str, str]:
    """Our DDS profile; a random domain on localhost unless the user chose a domain."""
    env = dict(os.environ)
    apply_default_dds_profile(env)
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(random.randint(1, 100))
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return env


def start_graph(args, env: dict[str, str], logs: Path, node,
                extra: dict | None = None) -> list[NodeProcess]:
    """The acquisition process, or the four nodes, started and publishing; ``extra``: more
    source parameters (fps, sizes)."""
    from stereofas_ros.ros.client import wait_for_topics

    attack = 'live' if args.material == 'live' else args.material
    source = {'synthetic.material': args.material, 'synthetic.loop_frames': args.loop_frames,
              **(extra or {})}
    session = {'output_dir': str(Path(args.out).resolve()), 'subject_id': args.subject,
               'attack_type': attack, 'distance_m': 0.5,
               'notes': f'stereofas demo, synthetic {args.material}'}
    if not args.separate:
        procs = [NodeProcess('acquisition', {**source, **session}, env=env,
                             log=logs / 'acquisition.log')]
        wait_for_topics(node, CAMERA_TOPICS + PIPELINE_TOPICS, timeout=60.0)
        return procs
    procs = [NodeProcess('camera_driver', source, env=env, log=logs / 'camera_driver.log')]
    wait_for_topics(node, CAMERA_TOPICS, timeout=30.0)
    for name in PIPELINE:
        procs.append(NodeProcess(name, env=env, log=logs / f'{name}.log'))
    wait_for_topics(node, PIPELINE_TOPICS, timeout=30.0)
    procs.append(NodeProcess('session_recorder', session, env=env,
                             log=logs / 'session_recorder.log'))
    return procs


def run(args) -> int:
    if args.seconds <= 0:
        raise StereofasError(f'expected --seconds > 0, got {args.seconds}')
    env = demo_environment()
    os.environ.update(env)
    import rclpy
    from rclpy.node import Node

    from stereofas_ros.ros.client import spin_for, trigger
    from stereofas_ros.ros.probe import CpuMeter, LatencyProbe

    logs = Path(tempfile.mkdtemp(prefix='stereofas_demo_logs_'))
    graph = 'one process (acquisition)' if not args.separate else 'separate nodes'
    print(f'ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}; {graph}; node logs in {logs}')
    procs: list[NodeProcess] = []
    rclpy.init()
    node = Node('stereofas_demo')
    try:
        procs = start_graph(args, env, logs, node)
        probe = LatencyProbe(node, PROBED)
        if not probe.wait_flowing(node, START_TIMEOUT_S):
            missing = sorted(t for t, n in probe.seen.items() if not n)
            raise StereofasError(f'expected every stream within {START_TIMEOUT_S:g} s, got'
                                 f' none on {", ".join(missing)} (node logs in {logs})')
        spin_for(node, WARM_UP_S)
        ok, msg = trigger(node, '/camera/recorder/start', timeout=30.0)
        if not ok:
            raise StereofasError(f'recorder/start failed: {msg}')
        folder = Path(msg.rsplit(' ', 1)[-1])
        print(f'recording {args.seconds:g} s into {folder}')
        cpu = CpuMeter({p.name: p.proc.pid for p in procs})
        cpu.start()
        probe.start()
        spin_for(node, args.seconds)
        latency = probe.stop()
        cores = cpu.stop()
        ok, msg = trigger(node, '/camera/recorder/stop', timeout=30.0)
        if not ok:
            raise StereofasError(f'recorder/stop failed: {msg}')
    finally:
        for p in reversed(procs):
            p.stop()
        node.destroy_node()
        rclpy.shutdown()
    summary = read_bag_summary(folder / 'bag')  # reads the bag back: proves it is complete
    _, extra = read_session_yaml(folder)
    print(f'\n{"topic":<34} {"count":>6} {"rate (Hz)":>10} {"dropped":>8}'
          f' {"latency p50/p95/p99 (ms)":>26}')
    for topic, info in sorted(summary['topics'].items()):
        rec = extra['topics'].get(topic, {})
        lat = latency.get(topic)
        text = '/'.join(f'{lat.latency_ms[q]:.0f}' for q in ('p50', 'p95', 'p99')) \
            if lat is not None and lat.latency_ms else '-'
        print(f'{topic:<34} {info["count"]:>6} {_rate(rec):>10} {rec.get("dropped", 0):>8}'
              f' {text:>26}')
    print('\nCPU (cores): ' + ', '.join(f'{n} {c:.2f}' for n, c in cores.items())
          + f'; total {sum(cores.values()):.2f}')
    print(f'\nbag: {folder / "bag"}\nsession: {folder / "session.yaml"}')
    return 0


def _rate(info: dict) -> str:
    first, last, n = info.get('first_ns'), info.get('last_ns'), info.get('count', 0)
    if first is None or last is None or n < 2 or last <= first:
        return '-'
    return f'{(n - 1) / ((last - first) / 1e9):.1f}'
