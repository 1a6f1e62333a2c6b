"""bag_replay: plays a recorded session bag onto its topics with the original timing.

Reads a rosbag2 folder (MCAP or sqlite3, as session_recorder or ``ros2 bag record`` wrote it)
and publishes the stored serialized messages as they are (no decode, no re-encode), at the
recorded pace times ``rate``, from ``start_offset`` seconds after the first message. Latched
topics (recorded from transient-local publishers) are replayed transient local. Services
``replay/pause`` and ``replay/resume`` (std_srvs/Trigger); ``publish_clock`` publishes the bag
time on ``/clock`` for ``use_sim_time`` consumers. ``start_paused`` (then ``replay/resume``)
or ``delay`` give subscribers time to connect before the first message. At the end it logs a
summary and stops (the process exits 0) unless ``loop`` is set. A bag that does not read is
reported naming the file and the problem, and the process exits non-zero (2: it cannot be
opened, 1: it broke while playing).
"""

from __future__ import annotations

import importlib
import threading
import time
from typing import Any

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_srvs.srv import Trigger

from stereofas_ros.bag import BagPlayback, ReplayClock, parse_remaps, select_topics
from stereofas_ros.errors import BagError, ConfigError, StereofasError
from stereofas_ros.ros.conversions import ns_to_stamp
from stereofas_ros.ros.params import Param, check_update, declare, make_qos, qos_params
from stereofas_ros.ros.runner import run_node

ACK_TIMEOUT_S = 2.0  # at the end, wait this long for reliable subscribers to get everything


def _remap_check(value: Any) -> str | None:
    try:
        parse_remaps(list(value))
    except ConfigError as exc:
        return str(exc)
    return None


SPECS = [
    Param('bag', '', 'rosbag2 folder (or .mcap / .db3 file) to play', read_only=True,
          check=lambda v: None if v else 'expected a bag path, got none'),
    Param('rate', 1.0, 'playback speed factor (2.0: twice as fast)', range=(0.001, 1000.0)),
    Param('loop', False, 'start over at the end instead of stopping'),
    Param('start_offset', 0.0, 'skip this many seconds after the first message (s)',
          read_only=True, range=(0.0, 1e7)),
    Param('start_paused', False, 'wait for replay/resume before playing', read_only=True),
    Param('delay', 0.0, 'wall-clock wait before the first message (s), e.g. for discovery',
          read_only=True, range=(0.0, 3600.0)),
    Param('topics', ['all'], "topics to play: names or patterns like '/camera/rgb/*';"
          " ['all']: every topic", read_only=True),
    Param('remap', [''], "remappings 'from:=to' (bag topic := published topic; relative"
          " names are in the node's namespace)", read_only=True, check=_remap_check),
    Param('publish_clock', False, 'publish the bag time as rosgraph_msgs/Clock on /clock',
          read_only=True),
    Param('clock_frequency', 100.0, '/clock publication rate (Hz)', read_only=True,
          range=(1.0, 1000.0)),
    *qos_params('qos', 'reliable', depth=10),
]
SPEC_BY_NAME = {p.name: p for p in SPECS}


def _msg_class(type_name: str):
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


class BagReplay(Node):
    """The replay node; see the module docstring. ``exit_when_done``: shut the node's context
    down at the end (what the executable does); otherwise :attr:`finished` is set."""

    def __init__(self, *, exit_when_done: bool = False, **kwargs) -> None:
        kwargs.setdefault('namespace', 'camera')
        super().__init__('bag_replay', **kwargs)
        self.exit_code = 0
        self.finished = threading.Event()
        self.published = 0
        self.loops = 0
        self.max_lateness = 0.0  # s: the latest a message went out after it was due
        self._exit_when_done = exit_when_done
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._last_clock: int | None = None
        try:  # run_node logs why it cannot start (one line) and exits with code 2
            self.p = declare(self, SPECS)
            self._setup()
        except StereofasError:
            self.close()
            self.destroy_node()
            raise
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_service(Trigger, 'replay/pause', self._on_pause)
        self.create_service(Trigger, 'replay/resume', self._on_resume)
        self._thread = threading.Thread(target=self._play, name='bag_replay', daemon=True)
        self._thread.start()

    # -- set-up ---------------------------------------------------------------------------

    def _absolute(self, name: str) -> str:
        if name.startswith('/'):
            return name
        ns = self.get_namespace().rstrip('/')
        return f'{ns}/{name}'

    def _setup(self) -> None:
        self.bag: BagPlayback | None = None
        if not self.p['bag']:
            raise ConfigError('expected the bag parameter (a rosbag2 folder), got none')
        remaps = {self._absolute(k): self._absolute(v)
                  for k, v in parse_remaps(self.p['remap']).items()}
        self.bag = bag = BagPlayback(self.p['bag'], on_problem=self._log_problem)
        selection = [s if s in ('', 'all') else self._absolute(s) for s in self.p['topics']]
        topics = select_topics(bag.topics, selection)
        unknown = sorted(set(remaps) - set(bag.topics))
        if unknown:
            raise ConfigError(f'expected remappings of topics in the bag, got {unknown}')
        if bag.start_ns is None or bag.end_ns is None:
            raise BagError(f'{bag.path}: expected messages to play, got an empty bag')
        offset_ns = int(round(self.p['start_offset'] * 1e9))
        if bag.start_ns + offset_ns > bag.end_ns:
            raise ConfigError(f"expected start_offset within the bag's"
                              f' {(bag.end_ns - bag.start_ns) / 1e9:.3f} s, got'
                              f' {self.p["start_offset"]:g} s')
        self.start_ns = bag.start_ns + offset_ns
        self.pubs: dict[str, Any] = {}
        by_output: dict[str, tuple[str, Any]] = {}
        for topic in topics:
            info = bag.topics[topic]
            out = remaps.get(topic, topic)
            if out in by_output:
                if by_output[out][0] != info.msgtype:
                    raise ConfigError(f'expected one type per published topic, got {out} as'
                                      f' {by_output[out][0]} and {info.msgtype}')
                self.pubs[topic] = by_output[out][1]
                continue
            try:
                msg_class = _msg_class(info.msgtype)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().warning(f'skipping {topic}: message type {info.msgtype} is'
                                          ' not installed')
                continue
            pub = self.create_publisher(msg_class, out, self._qos_for(info))
            by_output[out] = (info.msgtype, pub)
            self.pubs[topic] = pub
        if not self.pubs:
            raise ConfigError(f'expected a topic to play in {bag.path}, got none of {topics}'
                              ' with an installed message type')
        self.clock = ReplayClock(self.start_ns, self.p['rate'], paused=self.p['start_paused'])
        self.clock_pub = None
        if self.p['publish_clock']:
            self.clock_pub = self.create_publisher(Clock, '/clock', QoSProfile(
                depth=10, reliability=ReliabilityPolicy.RELIABLE))
            self.create_timer(1.0 / self.p['clock_frequency'], self._publish_clock)
        played = ', '.join(f'{t} -> {remaps[t]}' if t in remaps else t for t in self.pubs)
        self.get_logger().info(
            f'playing {bag.path} ({(bag.end_ns - self.start_ns) / 1e9:.2f} s, rate'
            f' {self.p["rate"]:g}{", looping" if self.p["loop"] else ""}'
            f'{", paused" if self.p["start_paused"] else ""}): {played}')

    def _qos_for(self, info) -> QoSProfile:
        if info.latched:
            return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(1, info.depth),
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL)
        return make_qos(self.p['qos.reliability'], self.p['qos.depth'])

    # -- playing (a thread: services and the clock timer run in the executor) --------------

    def _stopping(self) -> bool:
        """close() was called (Ctrl-C, SIGTERM) or the context is shut down."""
        return self._stop.is_set() or not self.context.ok()

    def _wait_until(self, t_ns: int) -> bool:
        """Sleep until bag time ``t_ns`` is due; False when stopping."""
        while not self._stopping():
            self._wake.clear()
            delay = self.clock.delay(t_ns)
            if delay is not None and delay <= 0:
                self.max_lateness = max(self.max_lateness, -delay)
                return True
            self._wake.wait(0.1 if delay is None else min(delay, 0.1))
        return False

    def _play(self) -> None:
        wall0 = time.monotonic()
        assert self.bag is not None
        try:
            if self.p['delay'] > 0 and self._stop.wait(self.p['delay']):
                return
            self.clock.restart(self.start_ns)
            while not self._stopping():
                for topic, t_ns, raw in self.bag.messages(list(self.pubs),
                                                          start_ns=self.start_ns):
                    if not self._wait_until(t_ns):
                        return
                    self.pubs[topic].publish(raw)
                    self.published += 1
                if not self.p['loop'] or self._stopping():
                    break
                self.loops += 1
                self._last_clock = None
                self.clock.restart(self.start_ns)
        except StereofasError as exc:
            self.exit_code = 1
            self.get_logger().error(f'replay stopped: {exc}')
        except Exception as exc:  # noqa: BLE001 - rclpy errors once the context is gone
            if not self._stopping():
                self.exit_code = 1
                self.get_logger().error(f'replay stopped: {type(exc).__name__}: {exc}')
        finally:
            if self.bag.problems:  # chunks that failed their CRC were skipped (logged)
                self.exit_code = 1
            self._finish(time.monotonic() - wall0)

    def _log_problem(self, text: str) -> None:
        self.get_logger().error(text)

    def _finish(self, wall_s: float) -> None:
        if not self._stopping():
            for pub in set(self.pubs.values()):
                try:
                    pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S))
                except Exception:  # noqa: BLE001 - best effort at the end
                    pass
            loops = f' ({self.loops + 1} passes)' if self.loops else ''
            self.get_logger().info(
                f'replayed {self.published} messages on {len(self.pubs)} topics{loops} in'
                f' {wall_s:.2f} s from {self.bag.path if self.bag else "?"} (at most'
                f' {self.max_lateness * 1e3:.1f} ms late)')
        self.finished.set()
        if self._exit_when_done and not self._stopping():
            self.context.try_shutdown()

    def _publish_clock(self) -> None:
        if self.clock_pub is None or self.finished.is_set():
            return
        assert self.bag is not None and self.bag.end_ns is not None
        now = min(self.clock.bag_now(), self.bag.end_ns)
        if self._last_clock is not None and now < self._last_clock:
            now = self._last_clock
        self._last_clock = now
        self.clock_pub.publish(Clock(clock=ns_to_stamp(now)))

    # -- callbacks ------------------------------------------------------------------------

    def _on_pause(self, _req, resp):
        if self.finished.is_set():
            resp.success, resp.message = False, 'the replay has finished'
            return resp
        changed = self.clock.pause()
        self._wake.set()
        resp.success = True
        at = (self.clock.bag_now() - self.start_ns) / 1e9
        resp.message = f'paused at {at:.3f} s' if changed else 'already paused'
        return resp

    def _on_resume(self, _req, resp):
        if self.finished.is_set():
            resp.success, resp.message = False, 'the replay has finished'
            return resp
        changed = self.clock.resume()
        self._wake.set()
        resp.success = True
        resp.message = 'resumed' if changed else 'not paused'
        return resp

    def _on_set_parameters(self, params):
        result = check_update(SPEC_BY_NAME, params)
        if not result.successful:
            return result
        for prm in params:
            if prm.name == 'rate':
                self.clock.set_rate(prm.value)
                self._wake.set()
            if prm.name in SPEC_BY_NAME:
                self.p[prm.name] = prm.value
        return result

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        thread = getattr(self, '_thread', None)
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)
        bag = getattr(self, 'bag', None)
        if bag is not None:
            bag.close()


def main(args: list[str] | None = None) -> int:
    nodes: list[BagReplay] = []

    def factory() -> BagReplay:
        nodes.append(BagReplay(exit_when_done=True))
        return nodes[-1]

    rc = run_node(factory, 'bag_replay', __doc__.split('\n')[0], SPECS, args)
    return nodes[0].exit_code if nodes else rc


if __name__ == '__main__':
    raise SystemExit(main())
