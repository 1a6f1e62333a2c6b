"""Runs inside a network namespace for test_orbbec_*.py (the Orbbec SDK never runs outside
one in the tests) and prints one JSON line of what it saw.

  python orbbec_probe.py source BAG [rate] [depth] [loop_captures]
                                    OrbbecSource until the recording ends (or, looping, that
                                    many captures)
  python orbbec_probe.py node BAG PARAMS_JSON SECONDS  camera_driver (or acquisition) node
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path


def interfaces() -> list[str]:
    """This network namespace's interfaces (/sys/class/net would show the host's)."""
    lines = Path('/proc/self/net/dev').read_text().splitlines()[2:]
    return sorted(line.split(':')[0].strip() for line in lines)


def probe_source(bag: str, rate: float, depth: bool, loop_captures: int = 0) -> dict:
    """Grab until the recording ends (or, with loop_captures, that many captures)."""
    from stereofas_ros.errors import DeviceError
    from stereofas_ros.sources import OrbbecConfig, OrbbecSource

    try:
        src = OrbbecSource(OrbbecConfig(playback_file=bag, rate=rate, depth=depth,
                                        loop=loop_captures > 0))
    except DeviceError as exc:
        return {'error': str(exc)}
    cal = src.calibration()
    caps, end = [], ''
    while not loop_captures or len(caps) < loop_captures:
        try:
            c = src.grab(len(caps))
        except DeviceError as exc:
            end = str(exc)
            break
        caps.append({'t': c.device_time_ns, 'ir00': int(c.ir[0, 0]),
                     'ir_dtype': str(c.ir.dtype), 'ir_max': int(c.ir.max()),
                     'ir_shape': list(c.ir.shape), 'rgb_shape': list(c.rgb.shape),
                     'rgb00': [int(v) for v in c.rgb[0, 0]],
                     'speckle_is_ir': bool((c.speckle == c.ir).all()),
                     'depth': None if c.depth_mm is None else sorted(
                         {int(v) for v in c.depth_mm.ravel()})})
    laser = src.set_laser(True)
    src.close()
    return {'sizes': src_sizes(cal), 'rgb': model(cal.rgb), 'ir': model(cal.ir),
            'R': cal.T_rgb_from_ir and list(cal.T_rgb_from_ir.rotation),
            't': cal.T_rgb_from_ir and list(cal.T_rgb_from_ir.translation),
            'notes': list(cal.notes), 'captures': caps, 'end': end, 'laser': laser}


def src_sizes(cal) -> dict:
    return {'rgb': [cal.rgb.width, cal.rgb.height], 'ir': [cal.ir.width, cal.ir.height]}


def model(m) -> dict:
    i = m.intrinsics
    return {'K': [i.fx, i.fy, i.cx, i.cy], 'size': [i.width, i.height],
            'D': list(m.distortion.coeffs), 'model': m.distortion.model.value}


def probe_node(bag: str, params: dict, seconds: float) -> dict:
    import rclpy
    from geometry_msgs.msg import TransformStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, Image
    from std_srvs.srv import SetBool

    from stereofas_ros.ros.conversions import image_to_numpy

    rclpy.init()
    kind = params.pop('node', 'camera_driver')
    if kind == 'acquisition':
        from stereofas_ros.nodes.acquisition import Acquisition as NodeClass
    else:
        from stereofas_ros.nodes.camera_driver import CameraDriver as NodeClass
    overrides = [Parameter(k, value=v) for k, v in {
        'source': 'orbbec', 'orbbec.playback_file': bag, 'fps': 120.0, **params}.items()]
    out: dict = {'topics': {}, 'log': []}
    try:
        node = NodeClass(parameter_overrides=overrides)
    except Exception as exc:  # noqa: BLE001 - what the runner would log at start
        rclpy.shutdown()
        return {'start_error': f'{type(exc).__name__}: {exc}'}
    sub = Node('probe', namespace='camera')
    lock = threading.Lock()
    got: dict[str, list] = {}

    def keep(topic, msg):
        with lock:
            if isinstance(msg, Image):
                arr = image_to_numpy(msg)
                got.setdefault(topic, []).append(
                    (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.encoding,
                     sorted({int(v) for v in arr.ravel()})[:3] if 'depth' in topic else None,
                     msg.header.frame_id))
            elif isinstance(msg, CameraInfo):
                got.setdefault(topic, []).append(
                    (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                     [float(v) for v in msg.k], [float(v) for v in msg.d],
                     [msg.width, msg.height]))
            else:
                got.setdefault(topic, []).append(
                    ([msg.transform.translation.x, msg.transform.translation.y,
                      msg.transform.translation.z], msg.header.frame_id, msg.child_frame_id))

    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    for s in ('rgb', 'ir', 'speckle', 'depth', 'aligned/depth'):
        sub.create_subscription(Image, f'{s}/image_raw', lambda m, t=s: keep(t, m), qos)
    for s in ('rgb', 'ir', 'depth'):
        sub.create_subscription(CameraInfo, f'{s}/camera_info', lambda m, t=s + '_info':
                                keep(t, m), qos)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    sub.create_subscription(TransformStamped, 'extrinsics/ir_to_rgb',
                            lambda m: keep('extrinsics', m), latched)
    laser = sub.create_client(SetBool, 'laser/set')
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(sub)
    end = time.monotonic() + seconds
    future = None
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.02)
        if future is None and laser.service_is_ready():
            future = laser.call_async(SetBool.Request(data=True))
    while future is not None and not future.done() and time.monotonic() < end + 2:
        ex.spin_once(timeout_sec=0.02)
    out['laser'] = (None if future is None or not future.done()
                    else [future.result().success, future.result().message])
    out['source_open'] = node.source is not None
    out['source_error'] = node.source_error
    with lock:
        out['topics'] = got
    node.close()
    node.destroy_node()
    sub.destroy_node()
    rclpy.shutdown()
    return out


def main() -> None:
    mode, bag = sys.argv[1], sys.argv[2]
    if mode == 'source':
        rate = float(sys.argv[3]) if len(sys.argv) > 3 else 8.0
        depth = len(sys.argv) <= 4 or sys.argv[4] == '1'
        out = probe_source(bag, rate, depth, int(sys.argv[5]) if len(sys.argv) > 5 else 0)
    else:
        out = probe_node(bag, json.loads(sys.argv[3]), float(sys.argv[4]))
    out['interfaces'] = interfaces()
    out['cwd_files'] = sorted(p.name for p in Path.cwd().iterdir())
    print('PROBE ' + json.dumps(out), flush=True)


if __name__ == '__main__':
    main()
