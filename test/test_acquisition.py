"""The one-process acquisition over real DDS: it publishes every topic of the separate nodes,
records through its recorder services the same bytes it publishes, and its depth and aligned
images are the ones the separate nodes' pipeline computes for the same frames (``stereofas
process`` runs exactly the nodes' stages: test_offline.py, test_reprocess_live.py)."""

from __future__ import annotations

import time

import numpy as np
import pytest
import yaml
from conftest import read_bag_messages, wait_until
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from stereofas_ros.contract import IMAGE, RECORDED_TOPICS
from stereofas_ros.offline import decode, process_bag
from stereofas_ros.pipeline import image_array
from stereofas_ros.ros.launch import NodeProcess

PARAMS = {'fps': 5.0, 'synthetic.loop_frames': 8, 'block_size': 13, 'hole_fill_max_area': 40,
          'ir.encoding': 'mono16', 'subject_id': 'acq-01', 'attack_type': 'print'}
COMPARED = ('/camera/depth/image_raw', '/camera/aligned/depth/image_raw',
            '/camera/aligned/ir/image_raw', '/camera/aligned/rgbi/image_raw')


def _call(node: Node, name: str) -> Trigger.Response:
    client = node.create_client(Trigger, name)
    try:
        assert client.wait_for_service(timeout_sec=20.0), name
        fut = client.call_async(Trigger.Request())
        assert wait_until(fut.done, timeout=20.0), name
        return fut.result()
    finally:
        node.destroy_client(client)


def _images(bag, topic: str) -> dict[int, np.ndarray]:
    out = {}
    for _, raw in read_bag_messages(bag).get(topic, []):
        msg = decode(raw, IMAGE)
        out[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = np.array(
            image_array(msg))
    return out


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    """A session recorded by the acquisition node through recorder/start and recorder/stop,
    and what a raw subscriber received meanwhile."""
    import rclpy

    out = tmp_path_factory.mktemp('acq')
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('acq_probe', context=ctx)
    from conftest import Spinner

    spin = Spinner(ctx).start()
    spin.add(node)
    got: dict[str, int] = {t: 0 for t in COMPARED}
    qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)

    def count(t: str) -> None:
        got[t] += 1

    for t in COMPARED:
        node.create_subscription(Image, t, lambda _raw, t=t: count(t), qos, raw=True)
    proc = NodeProcess('acquisition', {**PARAMS, 'output_dir': str(out / 'sessions')},
                       log=out / 'acquisition.log')
    try:
        assert wait_until(lambda: all(got.values()), 60.0), (out / 'acquisition.log').read_text()
        resp = _call(node, '/camera/recorder/start')
        assert resp.success, resp.message
        again = _call(node, '/camera/recorder/start')
        assert not again.success and 'already recording' in again.message
        time.sleep(3.0)
        resp = _call(node, '/camera/recorder/stop')
        assert resp.success, resp.message
        assert proc.running()
    finally:
        proc.stop()
        spin.stop()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    folders = sorted((out / 'sessions').glob('*_acq-01'))
    assert len(folders) == 1
    return folders[0], resp.message, got


def test_every_topic_is_published_and_recorded(session):
    folder, summary, got = session
    assert all(n > 0 for n in got.values()), got
    messages = read_bag_messages(folder / 'bag')
    for rel in RECORDED_TOPICS:
        assert len(messages.get(f'/camera/{rel}', [])) > 0, rel
    assert len(messages['/camera/extrinsics/ir_to_rgb']) == 1
    assert 'recorded' in summary and str(folder) in summary
    doc = yaml.safe_load((folder / 'session.yaml').read_text())
    assert doc['metadata']['subject_id'] == 'acq-01'
    assert doc['metadata']['attack_type'] == 'print'
    assert doc['pipeline']['depth']['block_size'] == 13
    assert doc['pipeline']['align']['hole_fill_max_area'] == 40
    assert doc['stopped'] and doc['topics']['/camera/rgb/image_raw']['count'] > 0
    # one capture, one stamp: rgb, ir and speckle of each frame share it
    stamps = {t: {decode(raw, IMAGE).header.stamp.nanosec for _, raw in messages[t]}
              for t in ('/camera/rgb/image_raw', '/camera/ir/image_raw',
                        '/camera/speckle/image_raw')}
    assert stamps['/camera/rgb/image_raw'] == stamps['/camera/ir/image_raw'] \
        == stamps['/camera/speckle/image_raw']


def test_depth_and_alignment_equal_the_separate_nodes_pipeline(session, tmp_path):
    folder, _, _ = session
    report = process_bag(folder / 'bag', tmp_path / 'again' / 'bag', jobs=1)
    assert report.params.startswith('the ones recorded live')
    compared = 0
    for topic in COMPARED:
        live, again = _images(folder / 'bag', topic), _images(tmp_path / 'again' / 'bag', topic)
        common = sorted(set(live) & set(again))
        assert len(common) >= 5, (topic, len(live), len(again))
        for stamp in common:
            a, b = live[stamp].astype(np.int64), again[stamp].astype(np.int64)
            assert a.shape == b.shape
            if topic.endswith('depth/image_raw'):
                assert np.mean(np.abs(a - b) <= 1) >= 0.999, (topic, stamp)
            else:
                np.testing.assert_array_equal(a, b)
            compared += 1
    assert compared >= 20
