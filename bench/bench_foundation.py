"""Foundation benchmarks: synthetic render time, driver rate, recorder throughput.

Run: ``.venv/bin/python bench/bench_foundation.py [--seconds 10]`` (or ``make bench``).
Each figure is reported against a baseline measured in the same run:

- render: CPU time per frame as a fraction of the 30 fps frame period (one core = 1.0);
- driver: achieved rate / set rate, and the driver process's CPU as a fraction of one core;
- recorder (core): our BagWriter's throughput / rosbags' plain Writer on the same messages;
- recorder (live): frames recorded / frames the driver published, recorder CPU fraction.
Results go to bench/results/foundation.json.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from stereofas_ros.camera import default_rig_dir, load_rig  # noqa: E402
from stereofas_ros.sources import Material, SceneKind, SyntheticCamera, SyntheticConfig  # noqa: E402

RESULTS = ROOT / 'bench' / 'results'


def bench_render(frames: int = 60) -> dict:
    rig = load_rig(default_rig_dir())
    cases = {f'{m.value}@{d}m': SyntheticConfig(material=m, distance_m=d)
             for m in Material for d in (0.3, 0.5, 1.0)}
    cases['board'] = SyntheticConfig(scene=SceneKind.BOARD)  # the calibration scene
    out = {}
    for name, config in cases.items():
        cam = SyntheticCamera(rig, config)
        cam.render(0)
        w0, c0 = time.perf_counter(), time.process_time()
        for i in range(1, frames + 1):
            cam.render(i)
        wall = (time.perf_counter() - w0) / frames * 1e3
        cpu = (time.process_time() - c0) / frames * 1e3
        out[name] = {'wall_ms': round(wall, 2), 'cpu_ms': round(cpu, 2),
                     'core_fraction_at_30fps': round(cpu / (1000 / 30), 3)}
    return out


def _cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def bench_live(seconds: float) -> dict:
    """Driver and recorder as processes; a subscriber counts what the driver publishes."""
    import collections

    os.environ.setdefault('ROS_DOMAIN_ID', str(np.random.randint(101, 200)))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    from stereofas_ros.ros.dds import apply_default_dds_profile

    apply_default_dds_profile()
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image

    from stereofas_ros.ros.client import spin_for, trigger, wait_for_topics
    from stereofas_ros.ros.launch import NodeProcess
    from stereofas_ros.session import read_session_yaml

    tmp = Path(tempfile.mkdtemp(prefix='stereofas_bench_'))
    rclpy.init()
    node = Node('bench')
    counts: dict[str, int] = collections.Counter()
    for s in ('rgb', 'ir', 'speckle'):
        node.create_subscription(Image, f'/camera/{s}/image_raw',
                                 lambda _m, s=s: counts.update([s]), qos_profile_sensor_data,
                                 raw=True)
    driver = NodeProcess('camera_driver', {'fps': 30.0}, log=tmp / 'driver.log')
    recorder = None
    try:
        wait_for_topics(node, ['/camera/rgb/image_raw'], 30.0)
        recorder = NodeProcess('session_recorder', {'output_dir': str(tmp / 'sessions')},
                               log=tmp / 'recorder.log')
        ok, msg = trigger(node, '/camera/recorder/start', 30.0)
        assert ok, msg
        spin_for(node, 1.0)
        counts.clear()
        c_drv, c_rec = _cpu_seconds(driver.proc.pid), _cpu_seconds(recorder.proc.pid)
        t0 = time.monotonic()
        spin_for(node, seconds)
        elapsed = time.monotonic() - t0
        cpu_drv = (_cpu_seconds(driver.proc.pid) - c_drv) / elapsed
        cpu_rec = (_cpu_seconds(recorder.proc.pid) - c_rec) / elapsed
        ok, msg = trigger(node, '/camera/recorder/stop', 30.0)
        assert ok, msg
        folder = Path(msg.split('\n')[0].rsplit(' ', 1)[-1])
        _, extra = read_session_yaml(folder)
    finally:
        for p in (recorder, driver):
            if p:
                p.stop()
        node.destroy_node()
        rclpy.shutdown()
    topics = extra['topics']
    rec_rgb = topics['/camera/rgb/image_raw']
    span = (rec_rgb['last_ns'] - rec_rgb['first_ns']) / 1e9
    bag_bytes = sum(f.stat().st_size for f in (folder / 'bag').iterdir())
    session_s = (topics['/camera/rgb/image_raw']['last_ns']
                 - topics['/camera/rgb/image_raw']['first_ns']) / 1e9
    shutil.rmtree(tmp, ignore_errors=True)
    return {
        'driver': {'set_fps': 30.0,
                   'achieved_fps': {s: round(counts[s] / elapsed, 2) for s in counts},
                   'rate_ratio': round(min(counts.values()) / elapsed / 30.0, 3),
                   'cpu_core_fraction': round(cpu_drv, 3)},
        'recorder_live': {
            'recorded_rgb_fps': round((rec_rgb['count'] - 1) / span, 2),
            'dropped': {t: v['dropped'] for t, v in topics.items()},
            'write_MBps': round(bag_bytes / 1e6 / session_s, 1),
            'cpu_core_fraction': round(cpu_rec, 3)},
    }


def bench_writer(frames: int = 300) -> dict:
    """Our BagWriter vs rosbags' plain Writer, same serialized messages."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from stereofas_ros.bag import BagWriter

    ts = get_typestore(Stores.ROS2_KILTED)
    image = ts.types['sensor_msgs/msg/Image']
    header = ts.types['std_msgs/msg/Header']
    stamp = ts.types['builtin_interfaces/msg/Time']
    payloads = []
    for shape, enc, step in (((480, 640, 3), 'rgb8', 1920), ((400, 640), 'mono8', 640),
                             ((400, 640), 'mono8', 640)):
        data = np.random.default_rng(0).integers(0, 255, shape, dtype=np.uint8).ravel()
        msg = image(header(stamp(1, 0), 'f'), shape[0], shape[1], enc, 0, step, data)
        payloads.append(bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/Image')))
    topics = ['/camera/rgb/image_raw', '/camera/ir/image_raw', '/camera/speckle/image_raw']
    total = frames * sum(len(p) for p in payloads)
    tmp = Path(tempfile.mkdtemp(prefix='stereofas_bench_w_'))
    best = {'rosbags_Writer_MBps': 0.0, 'BagWriter_MBps': 0.0}
    try:
        for rnd in range(3):  # alternate, keep the best of each: the disk cache is noisy
            t = time.perf_counter()
            with Writer(tmp / f'plain{rnd}', version=9, storage_plugin=StoragePlugin.MCAP) as w:
                conns = [w.add_connection(tp, 'sensor_msgs/msg/Image', typestore=ts)
                         for tp in topics]
                for i in range(frames):
                    for c, p in zip(conns, payloads, strict=True):
                        w.write(c, i, p)
            rate = total / 1e6 / (time.perf_counter() - t)
            best['rosbags_Writer_MBps'] = max(best['rosbags_Writer_MBps'], rate)
            t = time.perf_counter()
            with BagWriter(tmp / f'ours{rnd}') as w:
                for tp in topics:
                    w.add_topic(tp, 'sensor_msgs/msg/Image')
                for i in range(frames):
                    for tp, p in zip(topics, payloads, strict=True):
                        w.write(tp, i, p)
            rate = total / 1e6 / (time.perf_counter() - t)
            best['BagWriter_MBps'] = max(best['BagWriter_MBps'], rate)
            shutil.rmtree(tmp / f'plain{rnd}')
            shutil.rmtree(tmp / f'ours{rnd}')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    results = best
    results = {k: round(v, 1) for k, v in results.items()}
    results['ratio_ours_over_rosbags'] = round(
        results['BagWriter_MBps'] / results['rosbags_Writer_MBps'], 3)
    return results


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=10.0)
    args = ap.parse_args()
    report = {'render': bench_render(), 'writer': bench_writer(), **bench_live(args.seconds)}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / 'foundation.json').write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
