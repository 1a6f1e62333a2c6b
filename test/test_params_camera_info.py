"""``set_camera_info`` without R (all zeros, what a monocular calibration may send) stores
R = identity, as one without P stores [K | 0]; an R that is not a rotation is refused."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import wait_until
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo
from sensor_msgs.srv import SetCameraInfo

from stereofas_ros.camera import IDENTITY9, load_camera_model
from stereofas_ros.nodes.camera_driver import CameraDriver
from stereofas_ros.ros.conversions import camera_info_from_model


def make_driver(ctx, tmp_path) -> CameraDriver:
    return CameraDriver(context=ctx, parameter_overrides=[
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'ir.yaml'))])


def call(node: Node, request: SetCameraInfo.Request, stream: str) -> SetCameraInfo.Response:
    client = node.create_client(SetCameraInfo, f'/camera/{stream}/set_camera_info')
    try:
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(request)
        assert wait_until(future.done, timeout=10.0)
        return future.result()
    finally:
        node.destroy_client(client)


@pytest.mark.parametrize('stream', ['rgb', 'ir'])
def test_set_camera_info_without_r_stores_identity(ros_context, spinner, tmp_path, stream):
    driver = spinner.add(make_driver(ros_context, tmp_path))
    infos: list[CameraInfo] = []
    probe = spinner.add(Node('probe', context=ros_context))
    probe.create_subscription(CameraInfo, f'/camera/{stream}/camera_info', infos.append,
                              qos_profile_sensor_data)
    info = camera_info_from_model(driver.models[stream])
    info.k[0] += 7.0
    info.r = [0.0] * 9
    info.p = [0.0] * 12  # P too: [K | 0], as before
    resp = call(probe, SetCameraInfo.Request(camera_info=info), stream)
    assert resp.success, resp.status_message
    saved = load_camera_model(tmp_path / f'{stream}.yaml')
    assert saved.rectification == IDENTITY9 and driver.models[stream].rectification == IDENTITY9
    assert saved.intrinsics.fx == info.k[0]
    np.testing.assert_array_equal(saved.P[:, :3], saved.K)
    # the frames published from now on carry R = I, not zeros
    assert wait_until(lambda: bool(infos) and infos[-1].k[0] == info.k[0], timeout=10.0)
    assert list(infos[-1].r) == list(IDENTITY9)


def test_set_camera_info_refuses_an_r_that_is_not_a_rotation(ros_context, spinner, tmp_path):
    driver = spinner.add(make_driver(ros_context, tmp_path))
    probe = spinner.add(Node('probe', context=ros_context))
    info = camera_info_from_model(driver.models['rgb'])
    info.r = [2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    resp = call(probe, SetCameraInfo.Request(camera_info=info), 'rgb')
    assert not resp.success and 'rotation' in resp.status_message
    assert not (tmp_path / 'rgb.yaml').exists()
    # a proper rotation (a stereo rectification) is kept as given
    c, s = np.cos(0.01), np.sin(0.01)
    info.r = [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0]
    assert call(probe, SetCameraInfo.Request(camera_info=info), 'rgb').success
    np.testing.assert_allclose(load_camera_model(tmp_path / 'rgb.yaml').R,
                               np.reshape(info.r, (3, 3)), atol=1e-12)
