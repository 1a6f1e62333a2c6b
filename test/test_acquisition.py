"""The one-process acquisition over real DDS: it publishes every topic of the separate nodes,
records through its recorder services the same bytes it publishes, and its depth and aligned
images are the ones the separate nodes' pipeline computes for the same frames (``stereofas
process`` runs exactly the nodes' stages: test_offline.py, test_reprocess_live.py)."""

from __future__ import annotations

import time
from pathlib import Path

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
from stereofas_ros.ros.probe import child_pids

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


@pytest.fixture(scope='module', params=['depth,align', 'depth', 'none'])
def session(request, tmp_path_factory):
    """A session recorded by the acquisition node through recorder/start and recorder/stop,
    and what a raw subscriber received meanwhile; its stages in child processes
    (``pipeline.processes``: both, the default; depth only; none)."""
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
    proc = NodeProcess('acquisition', {**PARAMS, 'output_dir': str(out / 'sessions'),
                                       'pipeline.processes': request.param},
                       log=out / 'acquisition.log')
    try:
        assert wait_until(lambda: all(got.values()), 60.0), (out / 'acquisition.log').read_text()
        stages = [n for n in request.param.split(',') if n != 'none']
        children = child_pids(proc.proc.pid)  # one stage process each, out of its GIL
        assert len(children) == len(stages), (request.param, children)
        for pid in children:
            cmdline = Path(f'/proc/{pid}/cmdline').read_bytes()
            assert b'from stereofas_ros.pipeline.stage_process import main' in cmdline
            assert '_rclpy' not in Path(f'/proc/{pid}/maps').read_text()  # no ROS there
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
    # /diagnostics is recorded too, with a status per stream and stage of this node
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    names = {s.name for _, raw in messages['/diagnostics']
             for s in deserialize_message(raw, DiagnosticArray).status}
    assert {'acquisition: rgb/image_raw', 'acquisition: depth/image_raw',
            'acquisition: aligned/depth/image_raw'} <= names, names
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


@pytest.mark.parametrize('processes', ['depth,align', 'none'])
def test_a_pushed_ir_calibration_and_live_parameters_reach_the_stages(ros_context, spinner,
                                                                     tmp_path, processes):
    """In process: ir/set_camera_info (what calibration_service calls) changes the IR model
    that depth/camera_info carries and the aligner is rebuilt with (in its child process or
    in this one); a live matcher parameter reaches the depth stage; a bad one is refused with
    the matcher's reason."""
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CameraInfo
    from sensor_msgs.srv import SetCameraInfo

    from stereofas_ros.camera import Intrinsics
    from stereofas_ros.nodes.acquisition import Acquisition
    from stereofas_ros.ros.conversions import camera_info_from_model

    acq = spinner.add(Acquisition(context=ros_context, parameter_overrides=[
        Parameter('fps', value=10.0), Parameter('synthetic.loop_frames', value=4),
        Parameter('pipeline.processes', value=processes),
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'ir.yaml'))]))
    probe = spinner.add(Node('probe', context=ros_context))
    infos: list[CameraInfo] = []
    probe.create_subscription(CameraInfo, '/camera/depth/camera_info', infos.append,
                              QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    assert wait_until(lambda: len(infos) > 2, 20.0)
    stage = acq.align_stage
    rebuilt: list[bool] = []
    run = stage.run

    def watched(*args):  # the stage's own flag, for every frame
        out = run(*args)
        rebuilt.append(stage.rebuilt)
        return out

    stage.run = watched
    assert wait_until(lambda: len(rebuilt) > 2, 20.0)
    model = acq.models['ir']
    new = type(model)(Intrinsics(model.intrinsics.fx * 1.01, model.intrinsics.fy,
                                 model.intrinsics.cx, model.intrinsics.cy, model.width,
                                 model.height), model.distortion, model.name)
    client = probe.create_client(SetCameraInfo, '/camera/ir/set_camera_info')
    assert client.wait_for_service(timeout_sec=10.0)
    fut = client.call_async(SetCameraInfo.Request(camera_info=camera_info_from_model(new)))
    assert wait_until(fut.done, 10.0) and fut.result().success, fut.result()
    seen = len(rebuilt)
    assert wait_until(lambda: infos and infos[-1].k[0] == new.intrinsics.fx, 10.0)
    assert wait_until(lambda: any(rebuilt[seen:]), 10.0)  # rebuilt for the new model
    if processes == 'none':
        assert stage.aligner is not None and stage.aligner.ir_model.intrinsics == new.intrinsics
    ok = acq.set_parameters([Parameter('block_size', value=13)])[0]
    assert ok.successful, ok.reason
    assert wait_until(lambda: acq.depth_stage is not None
                      and acq.depth_stage.config.block_size == 13, 10.0)
    bad = acq.set_parameters([Parameter('block_size', value=12)])[0]
    assert not bad.successful and 'odd block_size' in bad.reason
    assert acq.p['block_size'] == 13
