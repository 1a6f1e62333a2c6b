"""Fault injection, gaps are data: a stream that goes silent or whose publisher restarts is
an outage in session.yaml (with the messages missing); `bag repair` completes the
session.yaml a crash left open (table-driven where it is a table)."""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from conftest import wait_until  # noqa: E402
from test_recorder_node import trigger  # noqa: E402

from stereofas_ros.bag import OutageTracker  # noqa: E402
from stereofas_ros.cli import main  # noqa: E402
from stereofas_ros.nodes.session_recorder import SessionRecorder  # noqa: E402
from stereofas_ros.offline import record_synthetic_session  # noqa: E402
from stereofas_ros.ros.conversions import numpy_to_image  # noqa: E402
from stereofas_ros.session import read_session_yaml, write_session_yaml  # noqa: E402

MS = 1_000_000


def _feed(times_ms, publishers=None):
    t = OutageTracker(periods=5, min_gap_s=0.2)
    pubs = publishers or ['a'] * len(times_ms)
    return t, [t.observe('/x', int(ms * MS), p) for ms, p in zip(times_ms, pubs, strict=True)]


CASES = [
    # (id, receive times in ms, publishers, expected (cause, missed) of the outages)
    ('steady 30 Hz', [i * 33.3 for i in range(60)], None, []),
    ('jitter x3', [i * 33.3 + (60 if i == 30 else 0) for i in range(60)], None, []),
    ('2 s silent', [i * 33.3 for i in range(30)] + [3000 + i * 33.3 for i in range(30)], None,
     [('silent', 60)]),
    ('new publisher, no gap', [i * 33.3 for i in range(60)], ['a'] * 30 + ['b'] * 30, []),
    ('two publishers at 1 Hz', [i * 500 + (i % 2) for i in range(20)], ['a', 'b'] * 10, []),
    ('restart after 1 s', [i * 33.3 for i in range(30)] + [2000 + i * 33.3 for i in range(30)],
     ['a'] * 30 + ['b'] * 30, [('publisher restart', 30)]),
    ('slow 1 Hz topic, 3 s gap', [0, 1000, 2000, 3000, 6000], None, []),
    ('slow 1 Hz topic, 10 s gap', [0, 1000, 2000, 3000, 13000], None, [('silent', 9)]),
    ('two outages', [i * 10 for i in range(10)] + [500 + i * 10 for i in range(10)]
     + [1500 + i * 10 for i in range(10)], None, [('silent', 40), ('silent', 90)]),
]


@pytest.mark.parametrize('name,times,pubs,expected', CASES, ids=[c[0] for c in CASES])
def test_outage_table(name, times, pubs, expected):
    tracker, _ = _feed(times, pubs)
    assert [(o.cause, o.missed) for o in tracker.outages] == expected
    assert tracker.summary()['/x']['outages'] == len(expected)


def test_recorder_marks_a_silent_stream_and_a_publisher_restart(ros_context, spinner,
                                                                 tmp_path):
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    first = spinner.add(Node('driver', namespace='camera', context=ros_context))
    pub = first.create_publisher(Image, 'rgb/image_raw', qos)
    rec = spinner.add(SessionRecorder(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 's')),
        Parameter('qos.reliability', value='reliable'), Parameter('subject_id', value='s1')]))
    assert trigger(first, '/camera/recorder/start').success
    folder = rec.session.folder
    assert wait_until(lambda: pub.get_subscription_count() > 0, 10.0)
    img = numpy_to_image(np.zeros((4, 4), np.uint8), 'mono8', stamp=1)

    def burst(p, n=15):
        for _ in range(n):
            p.publish(img)
            time.sleep(0.02)

    burst(pub)
    time.sleep(0.6)  # silent for 30 periods
    burst(pub)
    first.destroy_publisher(pub)  # the driver restarts: a new publisher
    pub2 = first.create_publisher(Image, 'rgb/image_raw', qos)
    assert wait_until(lambda: pub2.get_subscription_count() > 0, 10.0)
    time.sleep(0.5)  # the restart took a while: an outage
    burst(pub2)
    assert wait_until(lambda: rec.session.bag.counts.get('/camera/rgb/image_raw', 0) >= 45,
                      10.0)
    assert trigger(first, '/camera/recorder/stop').success
    _, extra = read_session_yaml(folder)
    causes = [o['cause'] for o in extra['outages'] if o['topic'] == '/camera/rgb/image_raw']
    assert causes == ['silent', 'publisher restart'], extra['outages']
    topic = extra['topics']['/camera/rgb/image_raw']
    assert topic['outages'] == 2 and topic['outage_s'] >= 0.5 and topic['missed'] >= 15


def test_repair_completes_session_yaml(tmp_path, capsys):
    bag = record_synthetic_session(tmp_path / 'src' / 's', 3)
    folder = tmp_path / 's'
    shutil.copytree(bag.parent, folder)
    bag = folder / bag.name
    meta, extra = read_session_yaml(folder)
    extra.update(stopped=None, topics={})  # as a crash leaves it
    write_session_yaml(folder, meta, extra)
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:int(len(data) * 0.8)])  # cut off: no summary
    assert main(['bag', 'repair', str(bag)]) == 0
    assert 'completed (stopped, topics)' in capsys.readouterr().out
    _, extra = read_session_yaml(folder)
    assert extra['stopped'] is not None
    assert 'completed by stereofas bag repair' in extra['stop_reason']
    counts = {t: v['count'] for t, v in extra['topics'].items()}
    assert counts['/camera/rgb/camera_info'] >= 1 and sum(counts.values()) >= 6
    assert main(['bag', 'repair', str(bag)]) == 0  # a second repair leaves it as it is
    assert 'completed' not in capsys.readouterr().out


def test_the_acquisitions_in_process_recording_keeps_its_outages(tmp_path):
    """The one-process acquisition's recording (ros.InProcessRecording): a stream that stalls
    for 2 s at 30 Hz is an outage in session.yaml, as session_recorder's are; the others
    have zeros."""
    from rclpy.serialization import serialize_message

    from stereofas_ros.contract import IMAGE
    from stereofas_ros.ros.inprocess_recording import InProcessRecording
    from stereofas_ros.session import SessionMetadata, SessionWriter

    writer = SessionWriter.new_session(tmp_path / 'sessions', SessionMetadata.create(
        subject_id='gap-01', attack_type='live'))
    writer.write_yaml()
    now = [0]
    seen = []
    rec = InProcessRecording(writer, writer.open_bag(), {'raw': 0, 'depth': 0, 'aligned': 0},
                             lambda topic, exc: None, 5.0, seen.append, clock=lambda: now[0])
    raw = serialize_message(numpy_to_image(np.zeros((4, 4), np.uint8), 'mono8', stamp=1,
                                           frame_id='ir'))
    t0 = 1_800_000_000 * 10**9
    for i in range(90):  # 3 s at 30 Hz, the depth stream silent from 1 s to 3 s
        now[0] = t0 + i * 33_333_333
        rec.write('/camera/rgb/image_raw', IMAGE, raw)
        if i < 30 or i == 89:
            rec.write('/camera/depth/image_raw', IMAGE, raw)
    ok, msg = rec.finish({'raw': 0, 'depth': 0, 'aligned': 0})
    assert ok, msg
    assert [(o.topic, o.cause) for o in seen] == [('/camera/depth/image_raw', 'silent')]
    meta, extra = read_session_yaml(writer.folder)
    depth = extra['topics']['/camera/depth/image_raw']
    assert depth['count'] == 31 and depth['outages'] == 1 and depth['missed'] == 59  # frames 30-88
    assert depth['outage_s'] == pytest.approx(2.0, abs=0.001)
    assert extra['topics']['/camera/rgb/image_raw']['outages'] == 0
    assert [o['topic'] for o in extra['outages']] == ['/camera/depth/image_raw']
