"""Sensor resolution: IR 1280x800 (the module's OV9282) with RGB at 1280x960 or 1280x720 runs
the same graph (camera_driver, speckle_depth, d2c_aligner as processes): depth at 1280x800 and
aligned images at the RGB size, with valid depth over the face at the synthetic distance.

speckle_depth matches against a reference of the stream's size: the shipped 640x400
``config/rig/reference.png`` has a sibling ``reference_1280x800.png`` (the synthetic camera's
at sensor resolution), which the node picks for a 1280x800 stream."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest
from conftest import wait_until
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from test_bag_tools import process_env

from stereofas_ros.camera import default_rig_dir, load_rig
from stereofas_ros.pipeline import sized_reference_path
from stereofas_ros.ros.conversions import image_to_numpy
from stereofas_ros.ros.launch import NodeProcess

DISTANCE_M = 0.5
TOPICS = ('depth/image_raw', 'aligned/depth/image_raw', 'aligned/rgbi/image_raw')


def test_the_shipped_sensor_resolution_reference_is_the_synthetic_cameras():
    from stereofas_ros.sources import SyntheticCamera

    rig = load_rig(default_rig_dir())
    path = sized_reference_path(rig.projector.reference, 1280, 800)
    assert path.name == 'reference_1280x800.png'
    shipped = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert shipped is not None and shipped.dtype == np.uint16 and shipped.shape == (800, 1280)
    sensor = rig.at_resolution((1280, 800), (1280, 960))
    np.testing.assert_array_equal(shipped, SyntheticCamera(sensor).reference_image())


class Newest(Node):
    """The newest message of each topic, and how many arrived."""

    def __init__(self, context) -> None:
        super().__init__('resolution_probe', context=context)
        self.lock = threading.Lock()
        self.newest: dict[str, Image] = {}
        self.count = dict.fromkeys(TOPICS, 0)
        qos = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
        for t in TOPICS:
            self.create_subscription(Image, f'/camera/{t}', lambda m, t=t: self._add(t, m), qos)

    def _add(self, topic: str, msg: Image) -> None:
        with self.lock:
            self.newest[topic] = msg
            self.count[topic] += 1

    def same_capture(self, out: list) -> bool:
        """When the newest aligned depth and RGBI are of one capture, append (depth,
        aligned depth, RGBI) to ``out`` (the aligner publishes them one after the other: a
        look in between sees the next frame's depth beside the previous RGBI)."""
        with self.lock:
            a = self.newest.get('aligned/depth/image_raw')
            b = self.newest.get('aligned/rgbi/image_raw')
            if a is None or b is None or a.header.stamp != b.header.stamp:
                return False
            out.append((self.newest['depth/image_raw'], a, b))
            return True

    def ready(self, n: int) -> bool:
        with self.lock:
            return all(c >= n for c in self.count.values())


def centre_depth(depth: np.ndarray, frac: float = 0.15) -> np.ndarray:
    """The central window (+-frac of each side) of a depth image, mm."""
    h, w = depth.shape
    return depth[int(h * (0.5 - frac)):int(h * (0.5 + frac)),
                 int(w * (0.5 - frac)):int(w * (0.5 + frac))]


@pytest.mark.parametrize('rgb_size', [(1280, 960), (1280, 720)], ids=['rgb960', 'rgb720'])
def test_ir_1280x800_runs_the_same_graph(rgb_size, ros_context, spinner, tmp_path):
    env = process_env(tmp_path)
    rw, rh = rgb_size
    procs = [
        NodeProcess('camera_driver', {'fps': 2.0, 'ir.width': 1280, 'ir.height': 800,
                                      'rgb.width': rw, 'rgb.height': rh,
                                      'synthetic.distance_m': DISTANCE_M,
                                      'synthetic.motion': False},
                    env=env, log=tmp_path / 'driver.log'),
        NodeProcess('speckle_depth', {'sub_qos.reliability': 'reliable'}, env=env,
                    log=tmp_path / 'depth.log'),
        NodeProcess('d2c_aligner', {'sub_qos.reliability': 'reliable'}, env=env,
                    log=tmp_path / 'aligner.log'),
    ]
    probe = spinner.add(Newest(ros_context))

    def logs() -> str:
        return '\n'.join(f'--- {p.name}\n{p.log_path.read_text()}' for p in procs)

    try:
        assert wait_until(lambda: probe.ready(2), timeout=180.0), logs()
        snap: list[tuple[Image, Image, Image]] = []
        assert wait_until(lambda: probe.same_capture(snap), timeout=10.0), logs()
        depth_msg, aligned_msg, rgbi_msg = snap[0]
        assert all(p.running() for p in procs), logs()
    finally:
        rcs = [p.stop(timeout=20) for p in procs]
    assert rcs == [0, 0, 0], logs()
    assert 'reference_1280x800.png' in (tmp_path / 'depth.log').read_text()

    depth = image_to_numpy(depth_msg)
    assert depth.shape == (800, 1280) and depth.dtype == np.uint16
    aligned = image_to_numpy(aligned_msg)
    assert aligned.shape == (rh, rw) and aligned.dtype == np.uint16
    rgbi = image_to_numpy(rgbi_msg)
    assert rgbi.shape == (rh, rw, 4) and rgbi_msg.encoding == '8UC4'
    assert rgbi_msg.header.stamp == aligned_msg.header.stamp
    for name, img in (('depth', depth), ('aligned', aligned)):
        face = centre_depth(img)
        valid = face[face > 0]
        assert valid.size >= 0.8 * face.size, (name, valid.size / face.size)
        median = float(np.median(valid))
        assert abs(median - DISTANCE_M * 1000) < 60, (name, median)
    assert int((aligned > 0).sum()) >= 0.25 * aligned.size  # the wall behind too
    assert centre_depth(rgbi[..., 3]).mean() > 10  # IR960 in the 4th channel
