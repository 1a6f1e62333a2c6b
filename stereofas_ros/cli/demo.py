"""``stereofas demo``: the nodes as separate processes record a synthetic session."""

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


def add_parser(sub) -> None:
    p = sub.add_parser('demo', help='record a synthetic session (camera_driver, speckle_depth,'
                       ' d2c_aligner, session_recorder as separate processes)')
    p.add_argument('--seconds', type=float, default=10.0, help='recording length (s)')
    p.add_argument('--out', default='demo_sessions', help='output folder for sessions')
    p.add_argument('--material', default='live', choices=[m.value for m in Material])
    p.add_argument('--subject', default='demo', help='subject id written to the session')
    p.set_defaults(func=run)


def demo_environment() -> dict[str, str]:
    """Our DDS profile; a random domain on localhost unless the user chose a domain."""
    env = dict(os.environ)
    apply_default_dds_profile(env)
    if not env.get('ROS_DOMAIN_ID'):
        env['ROS_DOMAIN_ID'] = str(random.randint(1, 100))
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return env


def run(args) -> int:
    if args.seconds <= 0:
        raise StereofasError(f'expected --seconds > 0, got {args.seconds}')
    env = demo_environment()
    os.environ.update(env)
    import rclpy
    from rclpy.node import Node

    from stereofas_ros.ros.client import spin_for, trigger, wait_for_topics

    out = Path(args.out).resolve()
    logs = Path(tempfile.mkdtemp(prefix='stereofas_demo_logs_'))
    print(f'ROS_DOMAIN_ID={env["ROS_DOMAIN_ID"]}; node logs in {logs}')
    procs: list[NodeProcess] = []
    rclpy.init()
    node = Node('stereofas_demo')
    try:
        procs.append(NodeProcess('camera_driver', {'synthetic.material': args.material},
                                 env=env, log=logs / 'camera_driver.log'))
        wait_for_topics(node, CAMERA_TOPICS, timeout=30.0)
        for name in PIPELINE:
            procs.append(NodeProcess(name, env=env, log=logs / f'{name}.log'))
        wait_for_topics(node, PIPELINE_TOPICS, timeout=30.0)
        attack = 'live' if args.material == 'live' else args.material
        procs.append(NodeProcess('session_recorder', {
            'output_dir': str(out), 'subject_id': args.subject, 'attack_type': attack,
            'distance_m': 0.5, 'notes': f'stereofas demo, synthetic {args.material}'},
            env=env, log=logs / 'session_recorder.log'))
        ok, msg = trigger(node, '/camera/recorder/start', timeout=30.0)
        if not ok:
            raise StereofasError(f'recorder/start failed: {msg}')
        folder = Path(msg.rsplit(' ', 1)[-1])
        print(f'recording {args.seconds:g} s into {folder}')
        spin_for(node, args.seconds)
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
    print(f'\n{"topic":<34} {"count":>6} {"rate (Hz)":>10} {"dropped":>8}')
    for topic, info in sorted(summary['topics'].items()):
        rec = extra['topics'].get(topic, {})
        print(f'{topic:<34} {info["count"]:>6} {_rate(rec):>10} {rec.get("dropped", 0):>8}')
    print(f'\nbag: {folder / "bag"}\nsession: {folder / "session.yaml"}')
    return 0


def _rate(info: dict) -> str:
    first, last, n = info.get('first_ns'), info.get('last_ns'), info.get('count', 0)
    if first is None or last is None or n < 2 or last <= first:
        return '-'
    return f'{(n - 1) / ((last - first) / 1e9):.1f}'
