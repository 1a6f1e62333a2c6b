"""Time going backwards over DDS: ``bag_replay loop:=true`` + speckle_depth + d2c_aligner as
processes. Each pass of the loop starts again at the bag's first stamp; the synchronisers of
both nodes see time jump back, reset once (one log line each) and keep depth and aligned
images flowing on every pass."""

from __future__ import annotations

import threading

import pytest
from conftest import wait_until
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from test_bag_tools import process_env, record_session

from stereofas_ros.ros.conversions import stamp_to_ns
from stereofas_ros.ros.launch import NodeProcess

TOPICS = ('depth/image_raw', 'aligned/depth/image_raw', 'aligned/rgbi/image_raw')
PASSES = 3


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    """A 2 s session at the stream resolution of the shipped reference (RGB 640x480,
    IR 640x400)."""
    return record_session(tmp_path_factory.mktemp('loop_session'), 2.0,
                          size=(640, 480, 640, 400))


class Stamps(Node):
    """The stamps of each topic in arrival order."""

    def __init__(self, context) -> None:
        super().__init__('loop_probe', context=context)
        self.lock = threading.Lock()
        self.stamps: dict[str, list[int]] = {t: [] for t in TOPICS}
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        for t in TOPICS:
            self.create_subscription(
                Image, f'/camera/{t}',
                lambda m, t=t: self._add(t, stamp_to_ns(m.header.stamp)), qos)

    def _add(self, topic: str, stamp: int) -> None:
        with self.lock:
            self.stamps[topic].append(stamp)

    def passes(self, topic: str) -> list[list[int]]:
        """The stamps split where they fall back (a new pass of the loop)."""
        with self.lock:
            stamps = list(self.stamps[topic])
        out: list[list[int]] = []
        for s in stamps:
            if not out or s < out[-1][-1]:
                out.append([])
            out[-1].append(s)
        return out


def test_a_looped_bag_keeps_depth_and_aligned_flowing_on_every_pass(bag, ros_context,
                                                                    spinner, tmp_path):
    env = process_env(tmp_path)
    probe = spinner.add(Stamps(ros_context))
    procs = [
        NodeProcess('speckle_depth', {'sub_qos.reliability': 'reliable',
                                      'sub_qos.depth': 10}, env=env,
                    log=tmp_path / 'depth.log'),
        NodeProcess('d2c_aligner', {'sub_qos.reliability': 'reliable', 'sub_qos.depth': 10},
                    env=env, log=tmp_path / 'aligner.log'),
        NodeProcess('bag_replay', {'bag': str(bag), 'loop': True, 'delay': 3.0}, env=env,
                    log=tmp_path / 'replay.log'),
    ]

    def logs() -> str:
        return '\n'.join(f'--- {p.name}\n{p.log_path.read_text()}' for p in procs)

    def enough() -> bool:  # PASSES passes with frames, and the next one begun
        return all(len(probe.passes(t)) > PASSES for t in TOPICS)

    try:
        assert wait_until(enough, timeout=240.0), (
            {t: [len(p) for p in probe.passes(t)] for t in TOPICS}, logs())
        assert all(p.running() for p in procs), logs()
    finally:
        rcs = [p.stop(timeout=20) for p in procs]
    assert rcs == [0, 0, 0], logs()
    for t in TOPICS:
        passes = probe.passes(t)
        counts = [len(p) for p in passes[:PASSES]]
        assert all(c >= 10 for c in counts), (t, counts)  # ~60 frames a pass at 30 fps
        first = passes[0][0]
        for p in passes[1:PASSES + 1]:  # every pass is the bag again, from its start
            assert abs(p[0] - first) < 300_000_000, (t, p[0], first)
    # one line per reset (per pass), not one per message
    for name in ('depth', 'aligner'):
        text = (tmp_path / f'{name}.log').read_text()
        resets = text.count('time went back')
        assert PASSES <= resets <= len(probe.passes('depth/image_raw')) + 1, (name, text)
    assert 'Traceback' not in logs()
