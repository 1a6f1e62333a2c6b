"""Shared fixtures. ROS tests get a random ROS_DOMAIN_ID per test run and localhost discovery,
and each test its own rclpy context, cleaned up in ``finally``."""

from __future__ import annotations

import os
import random
import shutil
import tempfile
import threading
import time

import pytest

os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random().randint(1, 100)))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_LOG_DIR', os.path.join('/tmp', f'stereofas_test_logs_{os.getpid()}'))
# Nodes write calibration to $ROS_HOME by default: keep the user's ~/.ros out of the tests.
# The folder goes at the end of the run (pytest_unconfigure).
ROS_HOME = tempfile.mkdtemp(prefix='stereofas_test_home_')
os.environ['ROS_HOME'] = ROS_HOME


def pytest_unconfigure(config) -> None:
    shutil.rmtree(ROS_HOME, ignore_errors=True)


def _apply_dds() -> None:
    from stereofas_ros.ros.dds import apply_default_dds_profile

    apply_default_dds_profile()


_apply_dds()


class Spinner:
    """Spins nodes of one context in a background thread."""

    def __init__(self, context, multithreaded: bool = False) -> None:
        from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

        self.executor = (MultiThreadedExecutor(num_threads=4, context=context) if multithreaded
                         else SingleThreadedExecutor(context=context))
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._stop = False

    def add(self, *nodes):
        for n in nodes:
            self.executor.add_node(n)
        return nodes[0] if len(nodes) == 1 else nodes

    def _spin(self) -> None:
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context shut down under us at teardown
                if self._stop:
                    return
                raise

    def start(self) -> Spinner:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop = True
        self._thread.join(timeout=5)
        self.executor.shutdown(timeout_sec=2)


@pytest.fixture
def ros_context():
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.shutdown(context=ctx)


def _spinner(context, multithreaded: bool):
    s = Spinner(context, multithreaded)
    s.start()
    try:
        yield s
    finally:
        nodes = list(s.executor.get_nodes())
        s.stop()  # first: a callback running while its node is destroyed raises
        for n in nodes:
            close = getattr(n, 'close', None)
            if close:
                close()
            n.destroy_node()


@pytest.fixture
def spinner(ros_context):
    yield from _spinner(ros_context, False)


@pytest.fixture
def mt_spinner(ros_context):
    """A multi-threaded executor, for nodes whose services block (``multithreaded``)."""
    yield from _spinner(ros_context, True)


def wait_until(predicate, timeout: float, interval: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def read_bag_messages(bag) -> dict[str, list[tuple[int, bytes]]]:
    """topic -> [(log time, raw)] in log-time order, through rosbags."""
    from rosbags.rosbag2 import Reader

    out: dict[str, list[tuple[int, bytes]]] = {}
    with Reader(bag) as reader:
        for conn in reader.connections:
            out.setdefault(conn.topic, [])
        for conn, ts, raw in reader.messages():
            out[conn.topic].append((ts, bytes(raw)))
    return out
