"""Measuring a running graph as a user's viewer would: raw subscriptions that record, per
topic, how many messages arrived and their stamp-to-receive latency (receive time minus the
header stamp: capture to delivery), and the CPU time of processes by pid. Used by
``stereofas demo`` and bench/bench_live.py."""

from __future__ import annotations

import os
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

NS_PER_S = 1_000_000_000


def header_stamp_ns(raw: bytes) -> int:
    """header.stamp of a serialized (little-endian CDR) message that starts with a Header."""
    sec = int.from_bytes(raw[4:8], 'little', signed=True)
    return sec * NS_PER_S + int.from_bytes(raw[8:12], 'little')


@dataclass
class TopicFigures:
    """What one topic did over a window: messages, rate, latency percentiles (ms)."""

    count: int = 0
    rate_hz: float = 0.0
    latency_ms: dict[str, float] = field(default_factory=dict)


class LatencyProbe:
    """Raw best-effort subscriptions (a viewer's QoS) on ``topics`` (Image topics)."""

    def __init__(self, node: Node, topics: Iterable[str], depth: int = 5) -> None:
        self.topics = list(topics)
        self.samples: dict[str, list[tuple[int, int]]] = {t: [] for t in self.topics}
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.recording = False
        self.seen = dict.fromkeys(self.topics, 0)
        for t in self.topics:
            node.create_subscription(Image, t, lambda raw, t=t: self._on(t, raw), qos, raw=True)

    def _on(self, topic: str, raw: bytes) -> None:
        self.seen[topic] += 1
        if self.recording:
            self.samples[topic].append((time.time_ns(), header_stamp_ns(raw)))

    def wait_flowing(self, node: Node, timeout_s: float) -> bool:
        """Spin ``node`` until every topic has delivered a message (a source that prepares
        for a while, e.g. a pre-rendered loop at full resolution, must not eat the warm-up);
        False after ``timeout_s``."""
        from stereofas_ros.ros.client import spin_for

        end = time.monotonic() + timeout_s
        while not all(self.seen.values()):
            if time.monotonic() > end:
                return False
            spin_for(node, 0.2)
        return True

    def start(self) -> None:
        for v in self.samples.values():
            v.clear()
        self.t0 = time.time_ns()
        self.recording = True

    def stop(self) -> dict[str, TopicFigures]:
        self.recording = False
        span = (time.time_ns() - self.t0) / NS_PER_S
        out = {}
        for t, s in self.samples.items():
            lat = np.array([(rx - st) / 1e6 for rx, st in s])
            fig = TopicFigures(len(s), len(s) / span if span > 0 else 0.0)
            if lat.size:
                fig.latency_ms = {f'p{q}': float(np.percentile(lat, q)) for q in (50, 95, 99)}
            out[t] = fig
        return out


def child_pids(pid: int) -> list[int]:
    """The live children of a process (of all its threads), from /proc."""
    out: list[int] = []
    try:
        for tid in os.listdir(f'/proc/{pid}/task'):
            with open(f'/proc/{pid}/task/{tid}/children') as f:
                out += [int(c) for c in f.read().split()]
    except OSError:  # gone meanwhile
        pass
    return out


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, its finished children and its live descendants
    (the acquisition's stage processes) (s), from /proc."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:  # a descendant gone meanwhile
        return 0.0
    ticks = os.sysconf('SC_CLK_TCK')
    return sum(int(x) for x in fields[11:15]) / ticks + sum(
        cpu_seconds(c) for c in child_pids(pid))


class CpuMeter:
    """CPU cores used by processes between start() and stop() (1.0 = one core busy)."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids

    def start(self) -> None:
        self.t0 = time.monotonic()
        self.c0 = {n: cpu_seconds(p) for n, p in self.pids.items()}

    def stop(self) -> dict[str, float]:
        wall = time.monotonic() - self.t0
        return {n: (cpu_seconds(p) - self.c0[n]) / wall for n, p in self.pids.items()}
