"""Small client helpers for scripts and tests: wait for topics, call services, with timeouts."""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger

from stereofas_ros.errors import StereofasError


def wait_for_topics(node: Node, topics: Iterable[str], timeout: float) -> None:
    """Spin until every topic has a publisher; raises StereofasError after ``timeout`` s."""
    wanted = set(topics)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        names = {name for name, _ in node.get_topic_names_and_types()}
        if wanted <= names and all(node.count_publishers(t) for t in wanted):
            return
        rclpy.spin_once(node, timeout_sec=0.1)
    missing = sorted(wanted - {name for name, _ in node.get_topic_names_and_types()})
    raise StereofasError(f'expected topics {sorted(wanted)} within {timeout:g} s, missing'
                         f' {missing}')


def call(node: Node, srv_type, name: str, request=None, timeout: float = 10.0):
    """Call a service and return its response; raises StereofasError on a time-out."""
    client: Any = node.create_client(srv_type, name)
    try:
        if not client.wait_for_service(timeout_sec=timeout):
            raise StereofasError(f'expected service {name} within {timeout:g} s, got none')
        future = client.call_async(request if request is not None else srv_type.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
        if not future.done():
            raise StereofasError(f'expected an answer from {name} within {timeout:g} s')
        return future.result()
    finally:
        node.destroy_client(client)


def trigger(node: Node, name: str, timeout: float = 10.0) -> tuple[bool, str]:
    resp = call(node, Trigger, name, timeout=timeout)
    return bool(resp.success), str(resp.message)


def spin_for(node: Node, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=min(0.1, max(0.0, end - time.monotonic())))
