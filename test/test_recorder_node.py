"""session_recorder over real DDS: counts, metadata, permissions, both bag readers."""

from __future__ import annotations

import stat
import time

import numpy as np
import pytest
import yaml
from conftest import wait_until
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from stereofas_ros.nodes.session_recorder import SessionRecorder
from stereofas_ros.ros.conversions import numpy_to_image
from stereofas_ros.session import read_session_yaml

N = 40
META = {'subject_id': 'subj-01', 'attack_type': 'print', 'pai_id': 'A4-gloss-3',
        'lighting': 'office, 500 lx', 'distance_m': 0.45, 'operator': 'tester',
        'notes': 'two lines\nof notes'}


def trigger(node: Node, name: str) -> Trigger.Response:
    client = node.create_client(Trigger, name)
    try:
        assert client.wait_for_service(timeout_sec=10.0)
        fut = client.call_async(Trigger.Request())
        assert wait_until(fut.done, timeout=10.0)
        return fut.result()
    finally:
        node.destroy_client(client)


def make_recorder(ctx, tmp_path, **params) -> SessionRecorder:
    values = {'output_dir': str(tmp_path / 'sessions'), 'qos.reliability': 'reliable',
              'qos.depth': 200, **META, **params}
    return SessionRecorder(context=ctx,
                           parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])


@pytest.fixture
def fake_camera(ros_context, spinner):
    node = spinner.add(Node('fake_camera', namespace='camera', context=ros_context))
    qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    return node, node.create_publisher(Image, 'rgb/image_raw', qos), node.create_publisher(
        CameraInfo, 'rgb/camera_info', qos)


def test_records_what_was_published(ros_context, spinner, tmp_path, fake_camera):
    node, pub_img, pub_info = fake_camera
    rec = spinner.add(make_recorder(ros_context, tmp_path))
    resp = trigger(node, '/camera/recorder/start')
    assert resp.success, resp.message
    folder = rec.session.folder
    assert folder.name.endswith('_subj-01')
    assert wait_until(lambda: pub_img.get_subscription_count() and
                      pub_info.get_subscription_count(), timeout=10.0)
    sent = []
    for i in range(N):
        img = np.full((48, 64, 3), i, np.uint8)
        msg = numpy_to_image(img, 'rgb8', stamp=1_000_000_000 + i * 33_000_000, frame_id='f')
        pub_img.publish(msg)
        pub_info.publish(CameraInfo(width=64, height=48))
        sent.append(msg.header.stamp.nanosec)
    assert wait_until(lambda: rec.session.bag.counts.get('/camera/rgb/image_raw') == N and
                      rec.session.bag.counts.get('/camera/rgb/camera_info') == N, timeout=10.0)
    resp = trigger(node, '/camera/recorder/stop')
    assert resp.success, resp.message
    assert f'/camera/rgb/image_raw: {N} messages, 0 dropped' in resp.message
    assert not trigger(node, '/camera/recorder/stop').success  # nothing to stop any more

    # rosbags reads it back, message for message.
    from rosbags.highlevel import AnyReader

    with AnyReader([folder / 'bag']) as reader:
        conns = [c for c in reader.connections if c.topic == '/camera/rgb/image_raw']
        got = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    assert [m.header.stamp.nanosec for m in got] == sent
    assert [int(m.data[0]) for m in got] == list(range(N))
    # ... and so does the mcap library (with its ROS 2 decoder).
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(folder / 'bag' / 'bag.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [m for _, ch, _, m in reader.iter_decoded_messages()
                   if ch.topic == '/camera/rgb/image_raw']
    assert len(decoded) == N and decoded[0].width == 64 and decoded[0].encoding == 'rgb8'

    # Metadata: session.yaml and the bag's custom data.
    meta, extra = read_session_yaml(folder)
    assert meta.to_dict() == {**META}
    assert extra['topics']['/camera/rgb/image_raw']['count'] == N
    bag_meta = yaml.safe_load((folder / 'bag' / 'metadata.yaml').read_text())
    custom = bag_meta['rosbag2_bagfile_information']['custom_data']
    assert yaml.safe_load(custom['stereofas.session'])['subject_id'] == 'subj-01'
    # The calibration in use is copied in; everything is private.
    assert {p.name for p in (folder / 'calibration').iterdir()} >= {
        'ir.yaml', 'rgb.yaml', 'extrinsics.yaml', 'projector.yaml', 'reference.png'}
    for path in [folder, *folder.rglob('*')]:
        mode = stat.S_IMODE(path.stat().st_mode)
        assert mode == (0o700 if path.is_dir() else 0o600), (path, oct(mode))


def test_start_refuses_bad_metadata_and_records_nothing(ros_context, spinner, tmp_path):
    rec = spinner.add(make_recorder(ros_context, tmp_path, subject_id='../escape'))
    ok, msg = rec.start()
    assert not ok and 'subject_id' in msg
    assert not (tmp_path / 'sessions').exists() or not any((tmp_path / 'sessions').iterdir())
    # Live updates are checked too; a good one makes start work.
    res = rec.set_parameters([Parameter('subject_id', value='a/b')])[0]
    assert not res.successful and 'subject_id' in res.reason
    res = rec.set_parameters([Parameter('attack_type', value='banana')])[0]
    assert not res.successful
    assert rec.set_parameters([Parameter('subject_id', value='ok-7')])[0].successful
    ok, msg = rec.start()
    assert ok, msg
    # Metadata cannot change under a running session; a second start is refused.
    assert not rec.set_parameters([Parameter('notes', value='x')])[0].successful
    ok2, msg2 = rec.start()
    assert not ok2 and 'already recording' in msg2
    assert rec.stop()[0]


def test_two_sessions_never_share_a_folder(ros_context, spinner, tmp_path):
    rec = spinner.add(make_recorder(ros_context, tmp_path))
    folders = []
    for _ in range(2):
        ok, msg = rec.start()
        assert ok, msg
        folders.append(rec.session.folder)
        assert rec.stop()[0]
    assert folders[0] != folders[1]
    assert all((f / 'session.yaml').is_file() and (f / 'bag' / 'metadata.yaml').is_file()
               for f in folders)


def test_a_latched_topic_seen_first_through_a_subscriber_is_recorded(ros_context, spinner,
                                                                       tmp_path):
    """A topic enters the graph with its first subscriber (in the demo: the aligner waiting
    for the extrinsics), before the latched publisher exists; the recorder must wait for the
    publisher to choose the QoS, or it subscribes volatile and never gets the message."""
    from geometry_msgs.msg import TransformStamped
    from rclpy.qos import DurabilityPolicy

    topic = '/camera/extrinsics/ir_to_rgb'
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node = spinner.add(Node('latched_probe', context=ros_context))
    node.create_subscription(TransformStamped, topic, lambda _m: None, latched)
    rec = spinner.add(make_recorder(ros_context, tmp_path, autostart=True))
    assert wait_until(lambda: topic in dict(rec.get_topic_names_and_types()), timeout=10.0)
    time.sleep(2.5)  # discovery (every second) sees the subscriber-only topic twice or more
    pub = node.create_publisher(TransformStamped, topic, latched)
    pub.publish(TransformStamped(child_frame_id='camera_ir_optical_frame'))
    assert wait_until(lambda: rec.session.bag.counts.get(topic) == 1, timeout=10.0)
    sub = rec.session.subscriptions[topic]
    assert sub.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL  # latched: kept
    assert trigger(node, '/camera/recorder/stop').success
