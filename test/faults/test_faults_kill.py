"""Fault injection, kill -9: the real executables (camera_driver -> speckle_depth) as
processes; SIGKILL one of them and start it again: depth flows again at a subscriber, and the
capture time without depth (the largest gap between the stamps of the depth frames received)
is measured (the README's figure)."""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from conftest import wait_until  # noqa: E402

from stereofas_ros.ros.launch import NodeProcess  # noqa: E402

DRIVER = {'fps': 10.0, 'qos.depth': 5}
DEPTH = {'sub_qos.reliability': 'reliable', 'sub_qos.depth': 5}


def _env(tmp: Path) -> dict[str, str]:
    return {**os.environ, 'ROS_HOME': str(tmp / 'ros_home'), 'ROS_LOG_DIR': str(tmp / 'logs')}


def test_kill_9_of_each_node_then_the_graph_recovers(ros_context, spinner, tmp_path):
    probe = spinner.add(Node('kill_probe', context=ros_context))
    got: list[float] = []  # capture stamps (s) of the depth frames received
    probe.create_subscription(Image, '/camera/depth/image_raw',
                              lambda m: got.append(m.header.stamp.sec
                                                   + m.header.stamp.nanosec * 1e-9),
                              QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
    env = _env(tmp_path)
    procs = {'camera_driver': NodeProcess('camera_driver', DRIVER, env=env,
                                          log=tmp_path / 'driver.log'),
             'speckle_depth': NodeProcess('speckle_depth', DEPTH, env=env,
                                          log=tmp_path / 'depth.log')}
    lost: dict[str, float] = {}
    try:
        assert wait_until(lambda: len(got) >= 3, timeout=40.0), (
            (tmp_path / 'depth.log').read_text()[-2000:])
        for name, params in (('speckle_depth', DEPTH), ('camera_driver', DRIVER)):
            before = len(got) - 1
            os.kill(procs[name].proc.pid, signal.SIGKILL)
            procs[name].proc.wait(10)
            assert procs[name].proc.returncode == -signal.SIGKILL
            n = len(got)
            time.sleep(0.5)
            procs[name] = NodeProcess(name, params, env=env, log=tmp_path / f'{name}2.log')
            assert wait_until(lambda n=n: len(got) >= n + 3, timeout=40.0), name
            stamps = got[before:]
            lost[name] = max(b - a for a, b in zip(stamps, stamps[1:], strict=False))
            assert all(p.running() for p in procs.values())
    finally:
        for p in procs.values():
            p.stop()
    print(f'\nkill -9, capture seconds without depth at a subscriber (incl. a 0.5 s wait and'
          f' the restart): {lost}')
    assert all(v < 40.0 for v in lost.values())
