"""bag_replay timing benchmark: how closely a replay keeps the recorded timing.

    python bench/bench_replay.py [--seconds 3] [--rates 1 2] [--out bench/results/replay.json]

A synthetic session (640x480 RGB, 640x400 IR and speckle at 30 fps) is recorded straight into
a bag; the bag_replay executable plays it (a separate process, paused until this process'
raw reliable subscriptions matched) at each rate; per topic the span ratio (received span /
recorded span at that rate: 1.0 = no drift) and the interval error (|received - recorded
interval|, median and 75th percentile, against the frame period), and for rate 2 the /clock
rate against the wall clock. Timing across processes depends on the machine's load, so these
are figures, not test assertions.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stereofas_ros.offline import record_synthetic_session  # noqa: E402
from stereofas_ros.ros.dds import apply_default_dds_profile  # noqa: E402
from stereofas_ros.ros.launch import NodeProcess  # noqa: E402

TOPICS = ('/camera/rgb/image_raw', '/camera/ir/image_raw', '/camera/speckle/camera_info')


def recorded_times(bag: Path) -> dict[str, list[int]]:
    from rosbags.rosbag2 import Reader

    out: dict[str, list[int]] = {t: [] for t in TOPICS}
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic in out]
        for conn, ts, _ in reader.messages(connections=conns):
            out[conn.topic].append(ts)
    return out


def replay_once(bag: Path, rate: float, recorded: dict[str, list[int]]) -> dict:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image
    from std_srvs.srv import Trigger

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('bench_replay_probe', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got: dict[str, list[float]] = {t: [] for t in (*TOPICS, '/clock')}
    clocks: list[int] = []
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    subs = []
    for t in TOPICS:
        typ = CameraInfo if t.endswith('camera_info') else Image
        subs.append(node.create_subscription(
            typ, t, lambda _raw, t=t: got[t].append(time.monotonic()), qos, raw=True))

    def on_clock(msg: Clock) -> None:
        got['/clock'].append(time.monotonic())
        clocks.append(msg.clock.sec * 10**9 + msg.clock.nanosec)

    node.create_subscription(Clock, '/clock', on_clock, qos)
    proc = NodeProcess('bag_replay', {'bag': str(bag), 'start_paused': True, 'rate': rate,
                                      'publish_clock': True, 'topics': list(TOPICS)})
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(s.get_publisher_count() for s in subs):
            ex.spin_once(timeout_sec=0.05)
        client = node.create_client(Trigger, '/camera/replay/resume')
        client.wait_for_service(timeout_sec=10)
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        fut = client.call_async(Trigger.Request())
        t_resume = time.monotonic()
        while proc.running() and time.monotonic() < deadline + 120:
            ex.spin_once(timeout_sec=0.05)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
        assert fut.done()
    finally:
        proc.stop()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    out: dict = {'rate': rate, 'topics': {}}
    for t in TOPICS:
        rx, bag_t = got[t], [ts / 1e9 / rate for ts in recorded[t]]
        span = (rx[-1] - rx[0]) / (bag_t[-1] - bag_t[0])
        errs = sorted(abs((b1 - b0) - (r1 - r0)) for r0, r1, b0, b1 in
                      zip(rx, rx[1:], bag_t, bag_t[1:], strict=False))
        period = statistics.median(b - a for a, b in zip(bag_t, bag_t[1:], strict=False))
        out['topics'][t] = {'received': len(rx), 'recorded': len(bag_t),
                            'span_ratio': round(span, 4),
                            'interval_error_median_ms': round(statistics.median(errs) * 1e3, 2),
                            'interval_error_p75_ms': round(errs[int(0.75 * len(errs))] * 1e3,
                                                           2),
                            'period_ms': round(period * 1e3, 2)}
    playing = [i for i, t in enumerate(got['/clock']) if t > t_resume + 0.2]
    if len(playing) > 2:
        a, b = playing[0], playing[-1]
        out['clock_rate'] = round((clocks[b] - clocks[a]) / 1e9
                                  / (got['/clock'][b] - got['/clock'][a]), 3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=3.0)
    ap.add_argument('--rates', type=float, nargs='+', default=[1.0, 2.0])
    ap.add_argument('--out', type=Path,
                    default=Path(__file__).resolve().parent / 'results' / 'replay.json')
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    apply_default_dds_profile()
    with tempfile.TemporaryDirectory(prefix='bench_replay_') as tmp:
        bag = record_synthetic_session(Path(tmp) / 'session', round(args.seconds * 30))
        recorded = recorded_times(bag)
        runs = [replay_once(bag, rate, recorded) for rate in args.rates]
    for r in runs:
        print(f'rate {r["rate"]}: clock rate {r.get("clock_rate", "-")}')
        for t, v in r['topics'].items():
            print(f'  {t}: {v["received"]}/{v["recorded"]} received, span ratio'
                  f' {v["span_ratio"]:.4f}, interval error median'
                  f' {v["interval_error_median_ms"]:.2f} ms, p75 {v["interval_error_p75_ms"]:.2f}'
                  f' ms (period {v["period_ms"]:.1f} ms)')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({'machine': platform.machine(), 'cpus': os.cpu_count(),
                                    'runs': runs}, indent=1) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
