"""bag_replay over real DDS: a session recorded from the synthetic camera in the test is played
back by the bag_replay executable (a separate process) and received message for message, with
the original bytes, stamps and timing; rate, pause/resume, selection, remapping, latching,
/clock, looping, sqlite3 bags and broken bags."""

from __future__ import annotations

import importlib
import shutil
import time
from pathlib import Path

import pytest
from conftest import read_bag_messages, wait_until
from mcap.reader import make_reader
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger
from test_bag_tools import (
    ALL_TOPICS,
    RGB,
    header_stamp,
    make_broken_bags,
    process_env,
    record_session,
)

from stereofas_ros.contract import DIAGNOSTICS_TOPIC
from stereofas_ros.errors import StereofasError
from stereofas_ros.nodes.bag_replay import BagReplay
from stereofas_ros.ros.launch import NodeProcess

EXTRINSICS = '/camera/extrinsics/ir_to_rgb'
TYPES = {
    **{t: 'sensor_msgs/msg/Image' for t in ALL_TOPICS if t.endswith('image_raw')},
    **{t: 'sensor_msgs/msg/CameraInfo' for t in ALL_TOPICS if t.endswith('camera_info')},
    EXTRINSICS: 'geometry_msgs/msg/TransformStamped',
}


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    """A 3 s recording (320x240 RGB, 320x200 IR/speckle) and the messages by topic that a
    replay plays by default: all but the recorded /diagnostics (played only when named)."""
    bag = record_session(tmp_path_factory.mktemp('replay_session'), 3.0)
    messages = read_bag_messages(bag)
    assert messages.pop(DIAGNOSTICS_TOPIC)  # the recorder kept it
    return bag, messages


def msg_class(type_name: str):
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


class Collector:
    """Raw reliable subscriptions recording (receive time, bytes) per topic."""

    def __init__(self, node: Node, topics: dict[str, str], latched=()) -> None:
        self.node = node
        self.got: dict[str, list[tuple[float, bytes]]] = {t: [] for t in topics}
        self.subs = {}
        for topic, typ in topics.items():
            self.subs[topic] = self.add(topic, typ, latched=topic in latched)

    def add(self, topic: str, typ: str, latched: bool = False):
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                         else DurabilityPolicy.VOLATILE)
        self.got.setdefault(topic, [])
        return self.node.create_subscription(
            msg_class(typ), topic,
            lambda raw, t=topic: self.got[t].append((time.monotonic(), raw)), qos, raw=True)

    def matched(self, topics) -> bool:
        return all(self.subs[t].get_publisher_count() >= 1 for t in topics)

    def raws(self, topic: str) -> list[bytes]:
        return [raw for _, raw in self.got[topic]]


def trigger(node: Node, name: str) -> Trigger.Response:
    client = node.create_client(Trigger, name)
    try:
        assert client.wait_for_service(timeout_sec=10.0), name
        fut = client.call_async(Trigger.Request())
        assert wait_until(fut.done, timeout=10.0), name
        return fut.result()
    finally:
        node.destroy_client(client)


def start_replay(tmp_path: Path, params: dict, log_name: str = 'bag_replay.log') -> NodeProcess:
    return NodeProcess('bag_replay', params, env=process_env(tmp_path), log=tmp_path / log_name)


def play_paused_then_resume(node, collector, proc, topics) -> float:
    """Wait until the replay's publishers and our subscriptions matched, then resume; returns
    the monotonic time of the resume."""
    assert wait_until(lambda: collector.matched(topics), timeout=30.0), \
        proc.log_path.read_text()
    time.sleep(0.5)  # the replay's side of the matching, too
    t = time.monotonic()
    resp = trigger(node, '/camera/replay/resume')
    assert resp.success and resp.message == 'resumed', resp.message
    return t


def finish(proc: NodeProcess, timeout: float = 60.0) -> int:
    proc.proc.wait(timeout)
    return proc.proc.returncode


# -------------------------------------------------------------------------------- tests

def test_replays_every_message_with_the_original_bytes_and_timing(session, tmp_path,
                                                                  ros_context, spinner):
    bag, recorded = session
    node = spinner.add(Node('replay_probe', context=ros_context))
    col = Collector(node, TYPES, latched=(EXTRINSICS,))
    proc = start_replay(tmp_path, {'bag': str(bag), 'start_paused': True})
    try:
        play_paused_then_resume(node, col, proc, ALL_TOPICS)
        assert finish(proc) == 0, proc.log_path.read_text()  # ends by itself
    finally:
        proc.stop()
    log = proc.log_path.read_text()
    total = sum(len(v) for v in recorded.values())
    assert f'replayed {total} messages on {len(ALL_TOPICS)} topics' in log, log
    print('\n' + log.strip().splitlines()[-1])
    time.sleep(0.2)
    for topic in ALL_TOPICS:
        # Every message, in order, byte for byte (so with its original header stamp).
        assert col.raws(topic) == [raw for _, raw in recorded[topic]], topic
    stamps = [header_stamp(r) for r in col.raws(RGB)]
    assert stamps == [header_stamp(raw) for _, raw in recorded[RGB]]
    # How closely the timing is kept across processes is a figure: bench/bench_replay.py.


def test_rate_2_halves_the_duration_and_publishes_clock(session, tmp_path, ros_context,
                                                        spinner):
    bag, recorded = session
    node = spinner.add(Node('replay_probe', context=ros_context))
    col = Collector(node, {RGB: TYPES[RGB], '/clock': 'rosgraph_msgs/msg/Clock'})
    proc = start_replay(tmp_path, {'bag': str(bag), 'start_paused': True, 'rate': 2.0,
                                   'publish_clock': True, 'topics': [RGB]})
    try:
        t_resume = play_paused_then_resume(node, col, proc, [RGB, '/clock'])
        assert finish(proc) == 0, proc.log_path.read_text()
    finally:
        proc.stop()
    time.sleep(0.2)
    assert col.raws(RGB) == [raw for _, raw in recorded[RGB]]
    # /clock: the bag time, never going back, from the start to the end of the bag.
    clocks = []
    for _, raw in col.got['/clock']:
        sec = int.from_bytes(raw[4:8], 'little', signed=True)
        clocks.append(sec * 10**9 + int.from_bytes(raw[8:12], 'little'))
    whole = read_bag_messages(bag).values()  # the clock is the bag's: /diagnostics too
    start = min(ts for v in whole for ts, _ in v)
    end = max(ts for v in whole for ts, _ in v)
    assert clocks == sorted(clocks)
    assert start <= clocks[0] and clocks[-1] <= end
    assert end - clocks[-1] < 0.1e9
    rx_clock = [t for t, _ in col.got['/clock']]
    # Paused, the clock stands still at the start; playing, it runs at twice the wall time.
    assert {c for c, t in zip(clocks, rx_clock, strict=True) if t < t_resume} == {start}
    # Playing, it advances: the received clock values cover the bag (its rate against the
    # wall clock is a figure of bench/bench_replay.py).
    assert len({c for c, t in zip(clocks, rx_clock, strict=True) if t > t_resume}) > 10
    # What the node publishes is a rosgraph_msgs/Clock holding that time.
    first = deserialize_message(col.got['/clock'][0][1], Clock)
    assert first.clock.sec * 10**9 + first.clock.nanosec == clocks[0]


def test_pause_and_resume(session, tmp_path, ros_context, spinner):
    bag, recorded = session
    node = spinner.add(Node('replay_probe', context=ros_context))
    col = Collector(node, {RGB: TYPES[RGB]})
    proc = start_replay(tmp_path, {'bag': str(bag), 'start_paused': True, 'topics': [RGB]})
    n = len(recorded[RGB])
    try:
        t_resume = play_paused_then_resume(node, col, proc, [RGB])
        assert wait_until(lambda: len(col.got[RGB]) >= n // 3, timeout=10.0)
        resp = trigger(node, '/camera/replay/pause')
        assert resp.success and resp.message.startswith('paused at'), resp.message
        t_pause = time.monotonic()
        assert trigger(node, '/camera/replay/pause').message == 'already paused'
        time.sleep(1.5)
        during = [t for t, _ in col.got[RGB] if t > t_pause + 0.15]
        assert during == []  # nothing is published while paused
        assert proc.running()
        held = len(col.got[RGB])
        assert held < n
        resp = trigger(node, '/camera/replay/resume')
        assert resp.success and resp.message == 'resumed'
        assert finish(proc) == 0, proc.log_path.read_text()
    finally:
        proc.stop()
    time.sleep(0.2)
    assert col.raws(RGB) == [raw for _, raw in recorded[RGB]]  # nothing lost by pausing
    assert t_resume < t_pause


def test_topic_selection_remapping_and_latched_topics(session, tmp_path, ros_context,
                                                      spinner):
    bag, recorded = session
    node = spinner.add(Node('replay_probe', context=ros_context))
    col = Collector(node, {'/replayed/rgb': TYPES[RGB], RGB: TYPES[RGB],
                           '/camera/ir/image_raw': TYPES[RGB]})
    proc = start_replay(tmp_path, {
        'bag': str(bag), 'start_paused': True,
        'topics': ['rgb/image_raw', EXTRINSICS],  # relative names are in the namespace
        'remap': [f'{RGB}:=/replayed/rgb', 'extrinsics/ir_to_rgb:=/replayed/extrinsics']})
    try:
        play_paused_then_resume(node, col, proc, ['/replayed/rgb'])
        assert wait_until(lambda: len(col.got['/replayed/rgb']) >= 30, timeout=10.0)
        # The extrinsics went out near the start; a subscriber that joins now still gets
        # them: the topic is replayed latched, as it was recorded.
        late = col.add('/replayed/extrinsics', TYPES[EXTRINSICS], latched=True)
        assert wait_until(lambda: len(col.got['/replayed/extrinsics']) == 1, timeout=10.0)
        assert late.get_publisher_count() == 1
        assert node.count_publishers(RGB) == 0
        assert node.count_publishers('/camera/ir/image_raw') == 0
        assert node.count_publishers(EXTRINSICS) == 0
        assert finish(proc) == 0, proc.log_path.read_text()
    finally:
        proc.stop()
    time.sleep(0.2)
    assert col.raws('/replayed/rgb') == [raw for _, raw in recorded[RGB]]
    assert col.raws('/replayed/extrinsics') == [raw for _, raw in recorded[EXTRINSICS]]
    assert col.got[RGB] == [] and col.got['/camera/ir/image_raw'] == []


def test_loop_plays_again_until_stopped(session, tmp_path, ros_context, spinner):
    bag, recorded = session
    node = spinner.add(Node('replay_probe', context=ros_context))
    col = Collector(node, {RGB: TYPES[RGB]})
    proc = start_replay(tmp_path, {'bag': str(bag), 'start_paused': True, 'topics': [RGB],
                                   'loop': True, 'rate': 4.0})
    n = len(recorded[RGB])
    try:
        play_paused_then_resume(node, col, proc, [RGB])
        assert wait_until(lambda: len(col.got[RGB]) >= 2 * n + 5, timeout=30.0)
        assert proc.running()
    finally:
        assert proc.stop() == 0  # SIGINT: a clean exit
    frames = col.raws(RGB)
    want = [raw for _, raw in recorded[RGB]]
    assert frames[:n] == want and frames[n:2 * n] == want


def test_start_offset_skips_the_beginning(session, tmp_path, ros_context, spinner):
    bag, recorded = session
    node = spinner.add(Node('replay_probe', context=ros_context))
    col = Collector(node, {RGB: TYPES[RGB]})
    # start_offset counts from the bag's first message (a /diagnostics one may come first):
    # skip that lead and 1.5 s of the images
    bag_start = min(ts for v in read_bag_messages(bag).values() for ts, _ in v)
    start = min(ts for v in recorded.values() for ts, _ in v)
    offset = (start - bag_start) / 1e9 + 1.5
    proc = start_replay(tmp_path, {'bag': str(bag), 'start_paused': True, 'topics': [RGB],
                                   'start_offset': offset, 'rate': 2.0})
    try:
        play_paused_then_resume(node, col, proc, [RGB])
        assert finish(proc) == 0, proc.log_path.read_text()
    finally:
        proc.stop()
    time.sleep(0.2)
    want = [raw for ts, raw in recorded[RGB] if ts >= bag_start + round(offset * 1e9)]
    assert 0 < len(want) < len(recorded[RGB])
    assert col.raws(RGB) == want


def test_replays_a_sqlite3_bag(session, tmp_path, ros_context, spinner):
    bag, recorded = session
    sq = tmp_path / 'sqlite_bag'
    with Reader(bag) as reader, Writer(sq, version=9,
                                       storage_plugin=StoragePlugin.SQLITE3) as writer:
        conns = {c.id: writer.add_connection(
            c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
            offered_qos_profiles=c.ext.offered_qos_profiles) for c in reader.connections}
        for conn, ts, raw in reader.messages():
            writer.write(conns[conn.id], ts, raw)
    node = spinner.add(Node('replay_probe', context=ros_context))
    col = Collector(node, {RGB: TYPES[RGB], EXTRINSICS: TYPES[EXTRINSICS]},
                    latched=(EXTRINSICS,))
    proc = start_replay(tmp_path, {'bag': str(sq), 'start_paused': True, 'rate': 3.0,
                                   'topics': [RGB, EXTRINSICS]})
    try:
        play_paused_then_resume(node, col, proc, [RGB, EXTRINSICS])
        assert finish(proc) == 0, proc.log_path.read_text()
    finally:
        proc.stop()
    time.sleep(0.2)
    assert col.raws(RGB) == [raw for _, raw in recorded[RGB]]
    assert col.raws(EXTRINSICS) == [raw for _, raw in recorded[EXTRINSICS]]


def test_in_process_node_finishes_and_reports(session, ros_context, spinner):
    from rclpy.parameter import Parameter

    bag, recorded = session
    node = spinner.add(BagReplay(context=ros_context, parameter_overrides=[
        Parameter('bag', value=str(bag)), Parameter('rate', value=10.0)]))
    assert wait_until(node.finished.is_set, timeout=30.0)
    assert node.exit_code == 0
    assert node.published == sum(len(v) for v in recorded.values())
    probe = spinner.add(Node('replay_probe', context=ros_context))
    resp = trigger(probe, '/camera/replay/pause')
    assert not resp.success and 'finished' in resp.message
    # Bad parameters are refused with a reason; a missing bag is an error, not a hang.
    assert not node.set_parameters([Parameter('rate', value=0.0)])[0].successful
    with pytest.raises(StereofasError, match='bag'):
        BagReplay(context=ros_context, parameter_overrides=[Parameter('bag', value='')])


# ------------------------------------------------------------------------- broken bags

@pytest.fixture(scope='module')
def broken_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp('broken_replay')
    bags = make_broken_bags(root)
    # A complete file whose second chunk is damaged inside: opens, fails while playing.
    good = bags['truncated'][0].parent / 'good'
    damaged = root / 'damaged'
    shutil.copytree(good, damaged)
    mcap = damaged / 'good.mcap'
    with open(mcap, 'rb') as f:
        chunk = sorted(make_reader(f).get_summary().chunk_indexes,
                       key=lambda c: c.chunk_start_offset)[1]
    data = bytearray(mcap.read_bytes())
    records = chunk.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(chunk.compression) + 8
    data[records + 1:records + 9] = b'\xff' * 8  # the first record's length: impossible
    mcap.write_bytes(bytes(data))
    bags['damaged chunk'] = (damaged, mcap)
    return bags


@pytest.mark.parametrize('case', ['truncated', 'garbage', 'missing metadata.yaml',
                                  'empty folder', 'unparseable metadata.yaml',
                                  'damaged chunk'])
def test_broken_bags_end_with_a_clear_error(broken_bags, case, tmp_path):
    bag, culprit = broken_bags[case]
    proc = start_replay(tmp_path, {'bag': str(bag), 'rate': 5.0})
    try:
        rc = finish(proc, timeout=30.0)  # never hangs
    finally:
        proc.kill()
    log = proc.log_path.read_text()
    assert rc == (1 if case == 'damaged chunk' else 2), log
    assert 'Traceback' not in log
    assert str(culprit) in log, log
    line = next(x for x in log.splitlines() if str(culprit) in x)
    assert '[FATAL]' in line or '[ERROR]' in line
