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
from stereofas_ros.errors import DeviceError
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


class RecordingSource:
    """A frame source that records its life in a shared event list."""

    def __init__(self, events: list[str], name: str) -> None:
        self.events, self.name = events, name
        self.open = True

    def grab(self, index: int):
        raise DeviceError('expected no grab in this test')

    def close(self) -> None:
        assert self.open, f'{self.name} closed twice'
        self.open = False
        self.events.append(f'close {self.name}')


def recording_factory(driver: CameraDriver, events: list[str], fail: int = 0):
    """A stand-in for the driver's source factory: records each open with the fps it was
    asked for; the first ``fail`` opens raise DeviceError (a device that will not open)."""
    calls = []

    def make():
        calls.append(1)
        name = f'fps={driver.p["fps"]:g}'
        if len(calls) <= fail:
            events.append(f'open {name} failed')
            raise DeviceError(f'expected an openable video device, got none ({name})')
        for e in events:  # the device must be free: every earlier source closed
            if e.startswith('open ') and not e.endswith('failed'):
                assert f'close {e[5:]}' in events, (events, name)
        events.append(f'open {name}')
        return RecordingSource(events, name)

    return make


def _driver_with_recording_source(ros_context, tmp_path, fail: int = 0):
    driver = make_driver(ros_context, tmp_path, fps=30.0)
    driver.source.close()
    events: list[str] = ['open fps=30']
    driver.source = RecordingSource(events, 'fps=30')
    driver._make_source = recording_factory(driver, events, fail)  # instance attribute
    return driver, events


def test_fps_change_closes_the_old_source_before_opening_the_new(ros_context, tmp_path):
    driver, events = _driver_with_recording_source(ros_context, tmp_path)
    try:
        res = driver.set_parameters([Parameter('fps', value=15.0)])[0]
        assert res.successful, res.reason
        assert events == ['open fps=30', 'close fps=30', 'open fps=15']
        assert driver.source.name == 'fps=15' and driver.source.open
        assert driver.timer.timer_period_ns == pytest.approx(1e9 / 15.0)
    finally:
        driver.destroy_node()


def test_fps_change_that_cannot_open_the_source_says_so_and_keeps_a_clear_state(
        ros_context, tmp_path):
    # The new settings fail, the previous ones reopen: the change is refused with the reason,
    # and the driver runs on as before.
    driver, events = _driver_with_recording_source(ros_context, tmp_path, fail=1)
    try:
        res = driver.set_parameters([Parameter('fps', value=15.0)])[0]
        assert not res.successful
        assert 'could not open' in res.reason and 'previous settings are in use' in res.reason
        assert events == ['open fps=30', 'close fps=30', 'open fps=15 failed', 'open fps=30']
        assert driver.source.open and driver.p['fps'] == 30.0
        assert driver.get_parameter('fps').value == 30.0
        assert driver.timer.timer_period_ns == pytest.approx(1e9 / 30.0)
    finally:
        driver.destroy_node()
    # Neither opens: no source, said so on every tick, until a later change reopens one.
    driver, events = _driver_with_recording_source(ros_context, tmp_path, fail=2)
    try:
        res = driver.set_parameters([Parameter('fps', value=15.0)])[0]
        assert not res.successful and 'no frames until' in res.reason
        assert events[-2:] == ['open fps=15 failed', 'open fps=30 failed']
        assert driver.source is None and 'previous settings failed' in driver.source_error
        errors = driver.errors
        driver._on_timer()  # a tick without a source: counted, no exception
        assert driver.errors == errors + 1
        res = driver.set_parameters([Parameter('fps', value=15.0)])[0]
        assert res.successful, res.reason
        assert driver.source.name == 'fps=15' and driver.source_error == ''
    finally:
        driver.destroy_node()


def test_fps_change_keeps_the_synthetic_motion_continuous(ros_context, tmp_path):
    """The head-motion time is frame index / fps (+ an offset): after 10 s at 30 fps, a
    change to 10 fps must not jump the motion to 30 s. The frames just before and after the
    change lie one frame period apart in motion time, and so do their poses."""
    driver = make_driver(ros_context, tmp_path, fps=30.0)  # not spun: the index is ours
    try:
        driver.index = 300  # 300 frames captured; frame 300 is due next
        before = driver.source.camera
        t_last = before.config.time_s(299)
        assert t_last == pytest.approx(299 / 30.0)
        res = driver.set_parameters([Parameter('fps', value=10.0)])[0]
        assert res.successful, res.reason
        after = driver.source.camera
        assert after is not before and after.config.fps == 10.0
        t_next = after.config.time_s(300)
        assert 0.0 < t_next - t_last <= 1.0 / 10.0 + 1e-9
        assert t_next == pytest.approx(before.config.time_s(300), abs=1e-9)
        assert after.config.time_s(301) - t_next == pytest.approx(1.0 / 10.0)
        # the pose moves by what one frame period allows, not by a 20 s jump
        p0, p1 = before.pose(299), after.pose(300)
        assert abs(p1.a0 - p0.a0) < 0.012 * 2 * np.pi * 0.23 / 30.0 + 1e-9
        assert abs(p1.zc - p0.zc) < 0.005 * 2 * np.pi * 0.11 / 30.0 + 1e-9
        naive = type(after.config)(fps=10.0).time_s(300)
        assert naive - t_last > 20.0  # what index / fps alone would give
        # a later change of something else keeps the same clock
        assert driver.set_parameters([Parameter('synthetic.distance_m', value=0.6)])[
            0].successful
        assert driver.source.camera.config.time_s(300) == pytest.approx(t_next, abs=1e-12)
    finally:
        driver.destroy_node()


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
