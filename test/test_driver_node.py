"""camera_driver over real DDS: in-process (own context) and as a separate process."""

from __future__ import annotations

import collections
import threading
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from sensor_msgs.srv import SetCameraInfo

from stereofas_ros.camera import Intrinsics, default_rig_dir, load_camera_model, load_rig
from stereofas_ros.nodes.camera_driver import CameraDriver
from stereofas_ros.ros.conversions import (
    camera_info_from_model,
    extrinsics_from_transform,
    image_to_numpy,
    stamp_to_ns,
)
from stereofas_ros.ros.launch import NodeProcess

STREAMS = ('rgb', 'ir', 'speckle')
CONFIG = Path(__file__).resolve().parents[1] / 'config'


class Collector(Node):
    """Keeps every image and camera_info of the three streams."""

    def __init__(self, context, ns: str = '/camera') -> None:
        super().__init__('collector', context=context)
        self.lock = threading.Lock()
        self.images: dict[str, list[Image]] = collections.defaultdict(list)
        self.infos: dict[str, list[CameraInfo]] = collections.defaultdict(list)
        for s in STREAMS:
            self.create_subscription(Image, f'{ns}/{s}/image_raw',
                                     lambda m, s=s: self._add(self.images, s, m),
                                     qos_profile_sensor_data)
            self.create_subscription(CameraInfo, f'{ns}/{s}/camera_info',
                                     lambda m, s=s: self._add(self.infos, s, m),
                                     qos_profile_sensor_data)

    def _add(self, store, key, msg) -> None:
        with self.lock:
            store[key].append(msg)

    def count(self, n: int) -> bool:
        with self.lock:
            return all(len(self.images[s]) >= n and len(self.infos[s]) >= n for s in STREAMS)

    def stamps(self, store, stream) -> list[int]:
        with self.lock:
            return [stamp_to_ns(m.header.stamp) for m in store[stream]]


def make_driver(ctx, tmp_path, **params) -> CameraDriver:
    overrides = [Parameter('rgb.camera_info_url', value=str(tmp_path / 'rgb.yaml')),
                 Parameter('ir.camera_info_url', value=str(tmp_path / 'ir.yaml'))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    return CameraDriver(context=ctx, parameter_overrides=overrides)


def call(node: Node, srv_type, name: str, request, spinner_running: bool = True):
    client = node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=10.0), f'no service {name}'
        future = client.call_async(request)
        assert wait_until(future.done, timeout=10.0), f'no answer from {name}'
        return future.result()
    finally:
        node.destroy_client(client)


def test_three_streams_share_stamps_at_the_set_rate(ros_context, spinner, tmp_path):
    # A low rate: this checks the rate control and the stamps, not speed (bench/ does that),
    # so it must hold on a loaded CI machine too.
    fps = 10.0
    spinner.add(make_driver(ros_context, tmp_path, fps=fps))
    col = spinner.add(Collector(ros_context))
    assert wait_until(lambda: col.count(25), timeout=20.0), 'streams did not arrive'
    stamps = {s: col.stamps(col.images, s) for s in STREAMS}
    common = set(stamps['rgb']) & set(stamps['ir']) & set(stamps['speckle'])
    # Best-effort can lose a frame, but captures must share one stamp across streams.
    assert len(common) >= 0.9 * min(len(v) for v in stamps.values())
    intervals = np.diff(sorted(common)) / 1e9
    assert np.median(intervals) == pytest.approx(1.0 / fps, rel=0.05)
    # camera_info goes with every frame, with the frame's stamp and frame id.
    for s in STREAMS:
        info_stamps = set(col.stamps(col.infos, s))
        assert len(info_stamps & set(stamps[s])) >= 0.9 * len(stamps[s])
    with col.lock:
        rgb, ir, sp = col.images['rgb'][-1], col.images['ir'][-1], col.images['speckle'][-1]
        ir_info = col.infos['speckle'][-1]
    assert (rgb.encoding, rgb.width, rgb.height) == ('rgb8', 640, 480)
    assert (ir.encoding, ir.width, ir.height) == ('mono8', 640, 400)
    assert rgb.header.frame_id == 'camera_rgb_optical_frame'
    assert ir.header.frame_id == sp.header.frame_id == 'camera_ir_optical_frame'
    assert ir_info.header.frame_id == 'camera_ir_optical_frame' and ir_info.width == 640
    img = image_to_numpy(sp)
    assert img.shape == (400, 640) and img.std() > 5  # real speckle, not a blank frame


def test_extrinsics_are_latched(ros_context, spinner, tmp_path):
    spinner.add(make_driver(ros_context, tmp_path))
    late = spinner.add(Node('late', context=ros_context))
    got = []
    from geometry_msgs.msg import TransformStamped

    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    late.create_subscription(TransformStamped, '/camera/extrinsics/ir_to_rgb', got.append, qos)
    assert wait_until(lambda: got, timeout=10.0)
    ext = extrinsics_from_transform(got[0])
    rig = load_rig(default_rig_dir())
    assert ext.parent == 'camera_rgb_optical_frame' and ext.child == 'camera_ir_optical_frame'
    np.testing.assert_allclose(ext.t, rig.T_rgb_from_ir.t, atol=1e-12)


def test_set_camera_info_persists_and_applies(ros_context, spinner, tmp_path):
    driver = spinner.add(make_driver(ros_context, tmp_path))
    col = spinner.add(Collector(ros_context))
    model = driver.models['rgb']
    new = type(model)(Intrinsics(530.0, 531.0, 321.0, 238.0, 640, 480), model.distortion,
                      'stereofas_rgb')
    req = SetCameraInfo.Request(camera_info=camera_info_from_model(new))
    resp = call(col, SetCameraInfo, '/camera/rgb/set_camera_info', req)
    assert resp.success, resp.status_message
    saved = load_camera_model(tmp_path / 'rgb.yaml')
    assert saved.intrinsics == new.intrinsics
    # The next frames carry the new calibration.
    def newest_fx():
        with col.lock:
            return col.infos['rgb'][-1].k[0] if col.infos['rgb'] else None
    assert wait_until(lambda: newest_fx() == 530.0, timeout=5.0)
    # A second write keeps the first as .bak.
    req.camera_info.k[0] = 540.0
    assert call(col, SetCameraInfo, '/camera/rgb/set_camera_info', req).success
    assert load_camera_model(tmp_path / 'rgb.yaml.bak').intrinsics.fx == 530.0
    assert load_camera_model(tmp_path / 'rgb.yaml').intrinsics.fx == 540.0


@pytest.mark.parametrize('mutate, why', [
    (lambda ci: setattr(ci, 'width', 1280), '640x480'),
    (lambda ci: ci.k.__setitem__(0, 0.0), 'focal'),
    (lambda ci: ci.k.__setitem__(4, float('nan')), 'finite'),
    (lambda ci: setattr(ci, 'd', [0.1, 0.2]), 'coefficients'),
])
def test_set_camera_info_rejects_bad_input(ros_context, spinner, tmp_path, mutate, why):
    driver = spinner.add(make_driver(ros_context, tmp_path))
    client_node = spinner.add(Node('client', context=ros_context))
    good = camera_info_from_model(driver.models['rgb'])
    assert call(client_node, SetCameraInfo, '/camera/rgb/set_camera_info',
                SetCameraInfo.Request(camera_info=good)).success
    before = (tmp_path / 'rgb.yaml').read_bytes()
    bad = camera_info_from_model(driver.models['rgb'])
    mutate(bad)
    resp = call(client_node, SetCameraInfo, '/camera/rgb/set_camera_info',
                SetCameraInfo.Request(camera_info=bad))
    assert not resp.success
    assert why in resp.status_message
    assert (tmp_path / 'rgb.yaml').read_bytes() == before  # nothing overwritten
    assert driver.models['rgb'].intrinsics.fx == good.k[0]


def test_live_parameters_are_checked(ros_context, spinner, tmp_path):
    driver = spinner.add(make_driver(ros_context, tmp_path))
    res = driver.set_parameters([Parameter('synthetic.material', value='wood')])[0]
    assert not res.successful and 'synthetic.material' in res.reason
    res = driver.set_parameters([Parameter('fps', value=500.0)])[0]
    assert not res.successful
    res = driver.set_parameters([Parameter('rgb.width', value=320)])[0]
    assert not res.successful  # read-only
    res = driver.set_parameters([Parameter('synthetic.material', value='replay')])[0]
    assert res.successful
    assert driver.source.camera.config.material.value == 'replay'


def test_driver_as_a_separate_process(ros_context, spinner, tmp_path):
    proc = NodeProcess('camera_driver', {'fps': 15.0, 'ir.encoding': 'mono16',
                                         'rgb.camera_info_url': str(tmp_path / 'rgb.yaml'),
                                         'ir.camera_info_url': str(tmp_path / 'ir.yaml')},
                       log=tmp_path / 'driver.log', params_file=CONFIG / 'camera_driver.yaml')
    col = spinner.add(Collector(ros_context))
    try:
        assert wait_until(lambda: col.count(10), timeout=30.0), (
            tmp_path / 'driver.log').read_text()
        with col.lock:
            ir = col.images['ir'][-1]
        assert ir.encoding == 'mono16'
        arr = image_to_numpy(ir)
        assert arr.dtype == np.uint16 and arr.max() <= 1023 and arr.max() > 255
        assert proc.running()
    finally:
        assert proc.stop() == 0, (tmp_path / 'driver.log').read_text()
