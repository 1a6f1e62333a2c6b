"""session_recorder: records stereofas topics into one rosbag2 (MCAP) folder per session.

Messages are recorded as they arrive, serialized (raw subscriptions: no deserialization).
Services ``recorder/start`` and ``recorder/stop`` (std_srvs/Trigger); ``autostart`` starts a
session at launch. Each session folder (0700) holds ``bag/`` (metadata.yaml + MCAP, files
0600), ``session.yaml`` (metadata, counts, drops) and ``calibration/`` (the files in use).
"""

from __future__ import annotations

import importlib
from functools import partial
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from stereofas_ros.bag import BagWriter, OutageTracker, SequenceTracker
from stereofas_ros.bag import make_qos as bag_qos
from stereofas_ros.contract import (
    CAMERA_INFO,
    DIAGNOSTICS_TOPIC,
    IMAGE,
    POINT_CLOUD,
    RECORDED_TOPICS,
)
from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline import cdr_header_stamp_ns
from stereofas_ros.ros.diagnostics import DiagnosticsPublisher, diagnostics_params
from stereofas_ros.ros.params import Param, check_update, declare, make_qos, qos_params
from stereofas_ros.ros.pipeline_watch import PipelineWatch
from stereofas_ros.ros.recording import (
    METADATA,
    NO_OUTAGE,
    OUTAGE_SPEC,
    RECORDING_SPECS,
    RIG_DIR_SPEC,
    open_session,
    session_metadata,
    session_summary,
    stop_section,
)
from stereofas_ros.ros.runner import run_node
from stereofas_ros.session import SessionMetadata, SessionWriter

SPECS = [
    *RECORDING_SPECS,
    Param('topics', ['auto'], "topics to record; ['auto']: every stereofas topic that exists"
          ' (checked every second while recording)'),
    RIG_DIR_SPEC,
    Param('pipeline.depth_node', 'speckle_depth', 'the depth node whose stage parameters'
          ' session.yaml records (relative to this namespace, or absolute; empty: none)',
          read_only=True),
    Param('pipeline.align_node', 'd2c_aligner', 'the alignment node whose stage parameters'
          ' session.yaml records (empty: none)', read_only=True),
    OUTAGE_SPEC,
    *qos_params('qos', 'best_effort', depth=10),
    *diagnostics_params(),
]
SPEC_BY_NAME = {p.name: p for p in SPECS}


def _msg_class(type_name: str):
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


class _Session:
    """One recording: its SessionWriter (folder, bag, session.yaml) and drop tracking."""

    def __init__(self, writer: SessionWriter, bag: BagWriter, outage_periods: float) -> None:
        self.writer = writer
        self.folder = writer.folder
        self.bag = bag
        self.seq = SequenceTracker()
        self.outages = OutageTracker(outage_periods)
        self.subscriptions: dict[str, Any] = {}


class SessionRecorder(Node):
    """The recorder node; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'camera')
        super().__init__('session_recorder', **kwargs)
        self.p = declare(self, SPECS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.session: _Session | None = None
        self.last_summary = ''
        self.create_service(Trigger, 'recorder/start', self._on_start)
        self.create_service(Trigger, 'recorder/stop', self._on_stop)
        # /diagnostics: per recorded topic, received rate, sequence drops, stamp-to-receive
        self.diag = DiagnosticsPublisher.from_params(self, self.p)
        self.diag_rx: dict[str, tuple[Any, bool]] = {}  # topic -> (stream, has a header)
        self.pipeline = PipelineWatch(self, {'depth': self.p['pipeline.depth_node'],
                                             'align': self.p['pipeline.align_node']})
        self.discovery = self.create_timer(1.0, self._discover)
        if self.p['autostart']:
            ok, msg = self.start()
            (self.get_logger().info if ok else self.get_logger().error)(msg)

    # -- sessions -------------------------------------------------------------------------

    def metadata(self) -> SessionMetadata:
        return session_metadata(self.p)

    def start(self) -> tuple[bool, str]:
        if self.session is not None:
            return False, f'already recording into {self.session.folder}'
        try:
            writer, bag = open_session(self.p, self._record_pipeline)
        except (StereofasError, OSError) as exc:
            return False, f'cannot start a session: {exc}'
        self.session = _Session(writer, bag, self.p['outage.periods'])
        self._discover()
        return True, f'recording into {writer.folder}'

    def stop(self, reason: str | None = None) -> tuple[bool, str]:
        """End the session; ``reason``: why it ended by itself (a write failed), kept in
        session.yaml as ``stop_reason``."""
        s = self.session
        if s is None:
            return False, 'not recording'
        self.session = None
        for sub in s.subscriptions.values():
            self.destroy_subscription(sub)
        for topic in self.diag_rx:
            self.diag.remove(self.diag.relative(topic))
        self.diag_rx = {}
        stats = s.bag.stats
        drops = s.seq.summary()
        gaps = s.outages.summary()
        try:
            s.bag.close()
            topics: dict[str, dict[str, Any]] = {t: {
                'type': s.bag.topics[t], 'count': stats[t].count,
                          'dropped': drops.get(t, {}).get('dropped', 0),
                          'first_ns': stats[t].first_ns, 'last_ns': stats[t].last_ns,
                          **gaps.get(t, NO_OUTAGE)}
                      for t in s.bag.topics}
            self._record_pipeline(s.writer)
            s.writer.finish(topics, **stop_section(reason),
                            outages=[o.as_dict() for o in s.outages.outages])
        except (StereofasError, OSError) as exc:
            return False, f'session {s.folder} stopped with an error: {exc}'
        self.last_summary = session_summary(s.folder, topics)
        return True, self.last_summary

    def _record_pipeline(self, writer: SessionWriter) -> bool:
        """Put the pipeline nodes' stage parameters (as far as known) into the session;
        True when that changed what the session holds."""
        known = self.pipeline.params()
        before = writer.sections.get('pipeline')
        names = ', '.join(self.pipeline.names[s] for s in sorted(known)) or 'none'
        section: dict[str, Any] = dict(known)
        if self.pipeline.changes:
            section['changes'] = list(self.pipeline.changes)
        writer.set_pipeline(section, f'the live nodes ({names})')
        return writer.sections['pipeline'] != before

    def _wanted(self) -> list[str]:
        topics = [t for t in self.p['topics'] if t]
        if topics == ['auto']:
            topics = [*RECORDED_TOPICS, DIAGNOSTICS_TOPIC]
        return [self.resolve_topic_name(t) for t in topics]

    def _discover(self) -> None:
        """Subscribe to every wanted topic that now exists (keeps up with late publishers),
        and read the pipeline nodes' parameters once they run."""
        self.pipeline.poll()
        s = self.session
        if s is None:
            return
        if self._record_pipeline(s.writer):
            try:
                s.writer.write_yaml()
            except (StereofasError, OSError) as exc:
                self.get_logger().error(f'session.yaml not updated: {exc}',
                                        throttle_duration_sec=10.0)
        graph = dict(self.get_topic_names_and_types())
        for topic in self._wanted():
            if topic in s.subscriptions or topic not in graph:
                continue
            # A topic is in the graph as soon as it has a subscriber; until its publishers
            # are known its QoS is not (a latched one subscribed as volatile would miss its
            # message): try again at the next discovery.
            publishers = self.get_publishers_info_by_topic(topic)
            if not publishers:
                continue
            type_name = graph[topic][0]
            try:
                msg_class = _msg_class(type_name)
                qos, bag_profile = self._qos_for(publishers)
                s.bag.add_topic(topic, type_name, (bag_profile,))
            except (StereofasError, ImportError, AttributeError, ValueError) as exc:
                self.get_logger().error(f'cannot record {topic} ({type_name}): {exc}',
                                        throttle_duration_sec=10.0)
                continue
            s.subscriptions[topic] = self.create_subscription(
                msg_class, topic, lambda data, info, t=topic: self._on_message(t, data, info),
                qos, raw=True)
            self.get_logger().info(f'recording {topic} ({type_name})')
            if topic != DIAGNOSTICS_TOPIC and qos.durability != DurabilityPolicy.TRANSIENT_LOCAL:
                self.diag_rx[topic] = (
                    self.diag.stream(self.diag.relative(topic),
                                     dropped=partial(s.seq.dropped, topic)),
                    type_name in (IMAGE, CAMERA_INFO, POINT_CLOUD))

    def _qos_for(self, publishers):
        """Sensor-data QoS, except latched topics (all publishers transient local)."""
        if all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
               for i in publishers):
            return (QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL),
                    bag_qos('reliable', 'transient_local', depth=1))
        qos = make_qos(self.p['qos.reliability'], self.p['qos.depth'])
        return qos, bag_qos(self.p['qos.reliability'], 'volatile', depth=self.p['qos.depth'])

    def _on_message(self, topic: str, data: bytes, info) -> None:
        s = self.session
        if s is None:
            return
        gid = info.get('publisher_gid')
        key = bytes(gid['data']) if isinstance(gid, dict) and 'data' in gid else gid
        s.seq.observe(topic, key if key is not None else 'unknown',
                      info.get('publication_sequence_number'))
        now_ns = self.get_clock().now().nanoseconds
        gap = s.outages.observe(topic, now_ns, key)
        if gap is not None:  # a gap is data: logged, and kept in session.yaml at the stop
            self.get_logger().warning(gap.describe())
        rx = self.diag_rx.get(topic)
        if rx is not None:
            rx[0].tick(cdr_header_stamp_ns(data) if rx[1] else None)
        try:
            s.bag.write(topic, now_ns, data)
        except (StereofasError, OSError) as exc:
            # a full disk, an I/O error: the session ends here, what was written is kept
            reason = f'write failed on {topic}: {exc}'
            ok, msg = self.stop(reason)
            self.get_logger().error(f'recording stopped: {reason}' + ('' if ok else f'; {msg}'))

    # -- callbacks ------------------------------------------------------------------------

    def _on_start(self, _req, resp):
        resp.success, resp.message = self.start()
        return resp

    def _on_stop(self, _req, resp):
        resp.success, resp.message = self.stop()
        return resp

    def _on_set_parameters(self, params):
        result = check_update(SPEC_BY_NAME, params)
        if result.successful and self.session is not None and any(
                p.name in METADATA or p.name == 'output_dir' for p in params):
            result.successful = False
            result.reason = 'stop the session before changing its metadata or output_dir'
        if result.successful:
            self.p.update({p.name: p.value for p in params if p.name in SPEC_BY_NAME})
        return result

    def close(self) -> None:
        if self.session is not None:
            ok, msg = self.stop()
            (self.get_logger().info if ok else self.get_logger().error)(msg)


def main(args: list[str] | None = None) -> int:
    return run_node(SessionRecorder, 'session_recorder', __doc__.split('\n')[0], SPECS, args)


if __name__ == '__main__':
    raise SystemExit(main())
