"""d2c_aligner over real DDS: five outputs with the input stamp; bad inputs are refused."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from conftest import wait_until
from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from stereofas_ros.align import DepthToColor
from stereofas_ros.camera import default_rig_dir, load_rig
from stereofas_ros.nodes.d2c_aligner import D2CAligner
from stereofas_ros.ros.conversions import (
    camera_info_from_model,
    image_to_numpy,
    numpy_to_image,
    stamp_to_ns,
    transform_from_extrinsics,
)
from stereofas_ros.sources import SyntheticCamera, SyntheticConfig

RELIABLE = QoSProfile(depth=20, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
OUTPUTS = {'aligned/depth/image_raw': Image, 'aligned/ir/image_raw': Image,
           'aligned/rgbi/image_raw': Image, 'aligned/camera_info': CameraInfo,
           'aligned/points': PointCloud2}


class FakeModule(Node):
    """Publishes synthetic depth (ground truth), IR and RGB with one stamp per capture."""

    def __init__(self, context) -> None:
        super().__init__('fake_module', namespace='camera', context=context)
        self.rig = load_rig(default_rig_dir())
        self.cam = SyntheticCamera(self.rig, SyntheticConfig(distance_m=0.5))
        self.pubs = {s: (self.create_publisher(Image, f'{s}/image_raw', RELIABLE),
                         self.create_publisher(CameraInfo, f'{s}/camera_info', RELIABLE))
                     for s in ('depth', 'ir', 'rgb')}
        self.ext_pub = self.create_publisher(TransformStamped, 'extrinsics/ir_to_rgb', LATCHED)

    def publish_extrinsics(self, ext=None) -> None:
        self.ext_pub.publish(transform_from_extrinsics(ext or self.rig.T_rgb_from_ir))

    def publish(self, index: int, stamp: int, *, depth=None, depth_info=None, rgb_stamp=None):
        f = self.cam.render(index)
        ir_f, rgb_f = 'camera_ir_optical_frame', 'camera_rgb_optical_frame'
        depth = f.depth_ir_mm if depth is None else depth
        items = {
            'depth': (numpy_to_image(depth, '16UC1', stamp=stamp, frame_id=ir_f),
                      depth_info or camera_info_from_model(self.rig.ir, stamp=stamp,
                                                           frame_id=ir_f)),
            'ir': (numpy_to_image(f.ir, 'mono8', stamp=stamp, frame_id=ir_f),
                   camera_info_from_model(self.rig.ir, stamp=stamp, frame_id=ir_f)),
            'rgb': (numpy_to_image(f.rgb, 'rgb8', stamp=rgb_stamp or stamp, frame_id=rgb_f),
                    camera_info_from_model(self.rig.rgb, stamp=stamp, frame_id=rgb_f)),
        }
        for s, (img, info) in items.items():
            self.pubs[s][1].publish(info)
            self.pubs[s][0].publish(img)
        return f


class Outputs(Node):
    def __init__(self, context) -> None:
        super().__init__('outputs', context=context)
        self.lock = threading.Lock()
        self.got: dict[str, list] = {t: [] for t in OUTPUTS}
        for topic, typ in OUTPUTS.items():
            self.create_subscription(typ, f'/camera/{topic}',
                                     lambda m, t=topic: self._add(t, m), RELIABLE)

    def _add(self, topic, msg) -> None:
        with self.lock:
            self.got[topic].append(msg)

    def stamps(self, topic) -> list[int]:
        with self.lock:
            return [stamp_to_ns(m.header.stamp) for m in self.got[topic]]


@pytest.fixture
def graph(ros_context, spinner):
    fake = spinner.add(FakeModule(ros_context))
    aligner = spinner.add(D2CAligner(context=ros_context, parameter_overrides=[
        Parameter('sub_qos.reliability', value='reliable'), Parameter('sub_qos.depth', value=20)]))
    out = spinner.add(Outputs(ros_context))
    fake.publish_extrinsics()
    wanted = [fake.pubs[s][0] for s in fake.pubs] + [fake.pubs['depth'][1], fake.pubs['rgb'][1]]
    assert wait_until(lambda: all(p.get_subscription_count() for p in wanted)
                      and aligner.extrinsics is not None, timeout=10.0)
    return fake, aligner, out


def test_five_outputs_with_the_input_stamp(graph):
    fake, aligner, out = graph
    stamps = [1_700_000_000_000_000_000 + i * 33_333_333 for i in range(5)]
    frames = [fake.publish(i, s) for i, s in enumerate(stamps)]
    assert wait_until(lambda: all(len(out.stamps(t)) >= 5 for t in OUTPUTS), timeout=15.0), (
        {t: len(out.stamps(t)) for t in OUTPUTS}, aligner.rejected)
    for topic in OUTPUTS:
        assert out.stamps(topic)[:5] == stamps, topic
    with out.lock:
        depth_msg = out.got['aligned/depth/image_raw'][-1]
        rgbi_msg = out.got['aligned/rgbi/image_raw'][-1]
        cloud = out.got['aligned/points'][-1]
        info = out.got['aligned/camera_info'][-1]
    assert depth_msg.header.frame_id == 'camera_rgb_optical_frame'
    assert (depth_msg.encoding, depth_msg.width, depth_msg.height) == ('16UC1', 640, 480)
    assert info.width == 640 and info.k[0] == fake.rig.rgb.intrinsics.fx
    # The node's output is the core's, and the core's agrees with the ground truth.
    expected = DepthToColor(fake.rig.ir, fake.rig.rgb, fake.rig.T_rgb_from_ir).align_depth(
        frames[-1].depth_ir_mm)
    got = image_to_numpy(depth_msg)
    np.testing.assert_array_equal(got, expected)
    gt = frames[-1].depth_rgb_mm.astype(float)
    both = (got > 0) & (gt > 0)
    face = frames[-1].face_mask_rgb
    assert both[face].mean() > 0.95  # the RGB camera sees wider than the IR one: face only
    assert np.mean(np.abs(got[both] - gt[both]) <= 0.01 * gt[both]) > 0.98
    rgbi = image_to_numpy(rgbi_msg)
    assert rgbi_msg.encoding == '8UC4' and rgbi.shape == (480, 640, 4)
    np.testing.assert_array_equal(rgbi[..., :3], frames[-1].rgb)
    assert (cloud.width, cloud.height, cloud.point_step) == (640, 480, 20)
    assert [f.name for f in cloud.fields] == ['x', 'y', 'z', 'rgb', 'ir']


def test_bad_inputs_give_no_output_and_the_node_lives_on(graph):
    fake, aligner, out = graph
    base = 1_700_000_100_000_000_000
    # Depth image size not matching its camera_info.
    fake.publish(0, base, depth=np.ones((200, 320), np.uint16))
    # K with zeros.
    bad_info = camera_info_from_model(fake.rig.ir, stamp=base + 1)
    bad_info.k = [0.0] * 9
    fake.publish(1, base + 1, depth_info=bad_info)
    # RGB from another capture: unpaired beyond the (zero) slop.
    fake.publish(2, base + 2, rgb_stamp=base + 2_000_000_000)
    assert wait_until(lambda: aligner.rejected >= 2, timeout=10.0), aligner.rejected
    assert not out.stamps('aligned/depth/image_raw')
    # A good frame still goes through afterwards.
    fake.publish(3, base + 3)
    assert wait_until(lambda: base + 3 in out.stamps('aligned/depth/image_raw'), timeout=10.0)
    assert base + 2 not in out.stamps('aligned/depth/image_raw')
    assert sum(aligner.dropped.values()) >= 2  # the lone depth+ir of capture 2, and its rgb


def test_extrinsics_that_are_not_a_rotation_are_refused(graph):
    fake, aligner, out = graph
    good = aligner.extrinsics
    msg = transform_from_extrinsics(fake.rig.T_rgb_from_ir)
    msg.transform.rotation.x = float('nan')
    fake.ext_pub.publish(msg)
    fake.publish(0, 1_700_000_200_000_000_000)
    assert wait_until(lambda: out.stamps('aligned/depth/image_raw'), timeout=10.0)
    assert aligner.extrinsics == good  # the NaN transform was refused, the good one kept
