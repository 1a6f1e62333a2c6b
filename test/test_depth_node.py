"""speckle_depth over real DDS: depth with the speckle frame's stamp; bad input is refused."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from conftest import wait_until
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from stereofas_ros.camera import default_rig_dir, load_rig
from stereofas_ros.nodes.speckle_depth import SpeckleDepthNode
from stereofas_ros.ros.conversions import (
    camera_info_from_model,
    image_to_numpy,
    numpy_to_image,
    stamp_to_ns,
)
from stereofas_ros.sources import SyntheticCamera, SyntheticConfig

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
FRAME = 'camera_ir_optical_frame'


class Speckle(Node):
    def __init__(self, context) -> None:
        super().__init__('fake_speckle', namespace='camera', context=context)
        self.rig = load_rig(default_rig_dir())
        self.cam = SyntheticCamera(self.rig, SyntheticConfig(distance_m=0.5, motion=False))
        self.img = self.create_publisher(Image, 'speckle/image_raw', RELIABLE)
        self.info = self.create_publisher(CameraInfo, 'speckle/camera_info', RELIABLE)
        self.lock = threading.Lock()
        self.depth: list[Image] = []
        self.create_subscription(Image, 'depth/image_raw', self._got, RELIABLE)
        self.infos: list[CameraInfo] = []
        self.create_subscription(CameraInfo, 'depth/camera_info', self.infos.append, RELIABLE)

    def _got(self, msg) -> None:
        with self.lock:
            self.depth.append(msg)

    def stamps(self) -> list[int]:
        with self.lock:
            return [stamp_to_ns(m.header.stamp) for m in self.depth]

    def publish(self, stamp: int, img=None, encoding='mono8', info=True):
        frame = self.cam.render(0)
        img = frame.speckle if img is None else img
        if info:
            self.info.publish(camera_info_from_model(self.rig.ir, stamp=stamp, frame_id=FRAME))
        self.img.publish(numpy_to_image(img, encoding, stamp=stamp, frame_id=FRAME))
        return frame


@pytest.fixture
def graph(ros_context, spinner):
    fake = spinner.add(Speckle(ros_context))
    node = spinner.add(SpeckleDepthNode(context=ros_context, parameter_overrides=[
        Parameter('sub_qos.reliability', value='reliable'), Parameter('sub_qos.depth', value=10)]))
    assert wait_until(lambda: fake.img.get_subscription_count() and
                      fake.info.get_subscription_count(), timeout=10.0)
    return fake, node


def test_depth_has_the_speckle_stamp_and_is_right(graph):
    fake, node = graph
    stamps = [1_800_000_000_000_000_000 + i * 33_333_333 for i in range(3)]
    frames = [fake.publish(s) for s in stamps]
    assert wait_until(lambda: len(fake.stamps()) >= 3, timeout=20.0), node.rejected
    assert fake.stamps() == stamps
    with fake.lock:
        msg = fake.depth[-1]
    assert (msg.encoding, msg.header.frame_id, msg.width, msg.height) == (
        '16UC1', FRAME, 640, 400)
    depth = image_to_numpy(msg)
    face = frames[-1].face_mask
    truth = frames[-1].depth_ir_mm.astype(float)
    ok = (depth > 0) & face
    assert ok.sum() > 0.9 * face.sum()
    assert np.mean(np.abs(depth[ok] - truth[ok]) <= 0.01 * truth[ok]) > 0.97
    assert wait_until(lambda: len(fake.infos) >= 3, timeout=5.0)
    assert stamp_to_ns(fake.infos[-1].header.stamp) == stamps[-1]


def test_bad_frames_give_no_depth_and_a_dark_frame_gives_invalid_depth(graph):
    fake, node = graph
    base = 1_800_000_100_000_000_000
    fake.publish(base, img=np.zeros((200, 320), np.uint8))  # not the reference's size
    fake.publish(base + 1, img=np.zeros((400, 640, 3), np.uint8), encoding='rgb8')
    fake.publish(base + 2, info=False)  # no camera_info: never paired
    assert wait_until(lambda: node.rejected >= 2, timeout=10.0)
    fake.publish(base + 3, img=np.zeros((400, 640), np.uint8))  # all dark
    assert wait_until(lambda: base + 3 in fake.stamps(), timeout=10.0)
    assert fake.stamps() == [base + 3]
    with fake.lock:
        assert not image_to_numpy(fake.depth[-1]).any()


def test_reference_reload(graph, tmp_path, spinner, ros_context):
    fake, node = graph
    res = node.set_parameters([Parameter('reference', value=str(tmp_path / 'missing.png'))])[0]
    assert not res.successful and 'missing.png' in res.reason
    assert node.projector is not None  # the good reference is kept
    import cv2

    cv2.imwrite(str(tmp_path / 'ref.png'), fake.cam.reference_image())
    assert node.set_parameters([Parameter('reference', value=str(tmp_path / 'ref.png'))])[
        0].successful
    client = fake.create_client(Trigger, '/camera/depth/reload_reference')
    assert client.wait_for_service(timeout_sec=5.0)
    fut = client.call_async(Trigger.Request())
    assert wait_until(fut.done, timeout=10.0)
    assert fut.result().success and 'ref.png' in fut.result().message
    fake.publish(1_800_000_200_000_000_000)
    assert wait_until(lambda: fake.stamps(), timeout=20.0)
    res = node.set_parameters([Parameter('block_size', value=4)])[0]
    assert not res.successful and 'block_size' in res.reason
