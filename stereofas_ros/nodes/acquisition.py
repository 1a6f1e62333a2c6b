"""acquisition: source -> depth -> D2C -> (optional) recording in one process.

The camera_driver, speckle_depth, d2c_aligner and session_recorder of one module as one
node: frames are handed from stage to stage in memory (each stage in its own thread, see
``pipeline.StageThreads``), every message is serialized once, and the same bytes go to DDS
(``publish`` of serialized bytes) and, while recording, to the bag. It publishes every topic
the separate nodes publish, with the same stamps, frames and encodings, and offers their
services (``rgb|ir/set_camera_info``, ``depth/reload_reference``, ``recorder/start|stop``);
its parameters have the separate nodes' names, so one YAML serves both graphs. The separate
nodes stay, for graphs spread over hosts.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TransformStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_srvs.srv import Trigger

from stereofas_ros.align import POINT_FIELDS, pack_point_cloud, point_cloud
from stereofas_ros.bag import Outage
from stereofas_ros.camera import CameraModel, Extrinsics, Projector
from stereofas_ros.contract import (
    CAMERA_INFO,
    DEPTH_ENCODING,
    DIAGNOSTICS,
    DIAGNOSTICS_TOPIC,
    EXTRINSICS_TOPIC,
    IMAGE,
    RGBI_ENCODING,
    TRANSFORM,
)
from stereofas_ros.depth import MatcherConfig
from stereofas_ros.errors import StereofasError
from stereofas_ros.nodes.camera_driver import CameraDriver
from stereofas_ros.nodes.speckle_depth import MATCHER_SPECS, NOT_NODE_PARAMS
from stereofas_ros.nodes.speckle_depth import SPEC_BY_NAME as DEPTH_SPECS
from stereofas_ros.offline import camera_info_message, image_message, make_header
from stereofas_ros.pipeline import (
    AlignParams,
    AlignStage,
    DepthStage,
    RemoteAlignStage,
    RemoteDepthStage,
    StageProcess,
    StageThreads,
    ir_pixels,
    load_depth_calibration,
    reference_for_size,
)
from stereofas_ros.ros.conversions import (
    point_cloud_to_msg,
    transform_from_extrinsics,
)
from stereofas_ros.ros.inprocess_recording import InProcessRecording
from stereofas_ros.ros.newest_extrinsics import NewestExtrinsics
from stereofas_ros.ros.params import Param, check_update
from stereofas_ros.ros.recording import METADATA, OUTAGE_SPEC, RECORDING_SPECS, open_session
from stereofas_ros.ros.runner import run_node
from stereofas_ros.ros.stage_params import stage_from_params, stage_params
from stereofas_ros.session import SessionWriter

ALIGN_SPECS = stage_params(AlignParams)
DEPTH_FILES = ('projector_file', 'reference', 'baseline_m', 'z0_m')
PROCESS_CHOICES = ('depth,align', 'depth', 'align', 'none')
OWN_SPECS = (
    *(DEPTH_SPECS[n] for n in (*DEPTH_FILES, 'opencv_threads')),
    *MATCHER_SPECS,
    *ALIGN_SPECS,
    *RECORDING_SPECS,
    OUTAGE_SPEC,
    Param('pipeline.queue_size', 2, 'frames waiting at each stage at most (a slow stage drops'
          ' the oldest, counted)', read_only=True, range=(1, 30)),
    Param('pipeline.processes', 'depth,align', 'stages that run in a child process of their'
          " own (out of this process's interpreter lock, frames in shared memory); the others"
          ' run in threads of this process', read_only=True, choices=PROCESS_CHOICES),
)
OWN_BY_NAME = {p.name: p for p in OWN_SPECS}


@dataclass
class _Frame:
    """One capture on its way through the stages."""

    stamp: int
    rgb: np.ndarray
    ir: np.ndarray
    speckle: np.ndarray
    ir_encoding: str
    rgb_model: CameraModel
    ir_model: CameraModel
    rgb_frame: str
    ir_frame: str
    depth_mm: np.ndarray | None = None


class Acquisition(CameraDriver):
    """The one-process graph; see the module docstring."""

    NAME = 'acquisition'
    EXTRA_SPECS = OWN_SPECS

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if self.p['opencv_threads']:
            import cv2

            cv2.setNumThreads(int(self.p['opencv_threads']))
        self.add_on_set_parameters_callback(self._on_set_own_parameters)
        qos = self.pub_img['rgb'].qos_profile
        if self.pub_depth is None:  # the driver made them for the device's depth
            self.pub_depth = self.create_publisher(Image, 'depth/image_raw', qos)
            self.pub_depth_info = self.create_publisher(CameraInfo, 'depth/camera_info', qos)
        self.pub_aligned = {n: self.create_publisher(Image, f'aligned/{n}/image_raw', qos)
                            for n in ('depth', 'ir', 'rgbi')}
        self.pub_aligned_info = self.create_publisher(CameraInfo, 'aligned/camera_info', qos)
        self.pub_points = self.create_publisher(PointCloud2, 'aligned/points', qos)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.extrinsics: Extrinsics = replace(self.rig.T_rgb_from_ir,
                                              parent=self.p['rgb.frame_id'],
                                              child=self.p['ir.frame_id'])
        self._newest = NewestExtrinsics(self.extrinsics)
        self.create_subscription(TransformStamped, EXTRINSICS_TOPIC, self._on_extrinsics,
                                 latched)
        self.projector: Projector | None = None
        self.reference: np.ndarray | None = None
        # the aligned images are published before the next frame is aligned: views of the
        # shared buffer will do (the depth goes on to the align stage: copied)
        self.processes = {n: StageProcess(n, copy_results=n != 'align')
                          for n in self.p['pipeline.processes'].split(',') if n != 'none'}
        self.depth_stage: DepthStage | RemoteDepthStage | None = None
        self.align_stage = self._new_align_stage(stage_from_params(AlignParams, self.p))
        self.load_reference()
        self.recording: InProcessRecording | None = None
        self._stop_lock = threading.Lock()  # stop() also from a failed write's thread
        self.published = {'raw': 0, 'depth': 0, 'aligned': 0}
        self.stages = StageThreads([('raw', self._raw_stage), ('depth', self._depth_stage),
                                    ('align', self._align_stage)],
                                   int(self.p['pipeline.queue_size']), self._on_stage_error)
        # /diagnostics (the driver's rgb / ir / speckle streams are ticked by the raw stage)
        st = self.stages.stats
        self.diag_depth = self.diag.stream('depth/image_raw', dropped=lambda: (
            st['depth'].dropped + st['depth'].failed))
        self.diag_aligned = self.diag.stream('aligned/depth/image_raw', dropped=lambda: (
            st['align'].dropped + st['align'].failed))
        for name, stream in (('depth', 'depth/image_raw'), ('align', 'aligned/depth/image_raw')):
            self.diag.set_queue(name, partial(self._queue_depth, name), stream=stream)
        self.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
                                 raw=True)
        self.create_service(Trigger, 'depth/reload_reference', self._on_reload)
        self.create_service(Trigger, 'recorder/start', self._on_start)
        self.create_service(Trigger, 'recorder/stop', self._on_stop)
        if self.p['autostart']:
            ok, msg = self.start()
            (self.get_logger().info if ok else self.get_logger().error)(msg)

    # -- the stages (each in its own thread) ----------------------------------------------

    def _publish(self, cap: Any, stamp: int) -> None:
        """The driver's capture: hand it to the stages (the timer returns at once)."""
        enc = self.p['ir.encoding']
        device_depth = cap.depth_mm if self.p['depth.source'] == 'device' else None
        self.stages.submit(_Frame(stamp, cap.rgb, ir_pixels(cap.ir, enc),
                                  ir_pixels(cap.speckle, enc), enc, self.models['rgb'],
                                  self.models['ir'], self.p['rgb.frame_id'],
                                  self.p['ir.frame_id'], device_depth))

    def _send(self, pub: Any, msgtype: str, data: bytes) -> None:
        pub.publish(data)
        rec = self.recording
        if rec is not None:
            try:
                rec.write(pub.topic_name, msgtype, data)
            except StereofasError as exc:  # stopped under us: the session is complete
                self.get_logger().debug(f'not recorded on {pub.topic_name}: {exc}')

    def _on_write_error(self, topic: str, exc: BaseException) -> None:
        """A write failed in the bag's thread (a full disk, an I/O error): the session ends,
        from a thread of its own (stopping waits for the bag's thread)."""
        threading.Thread(target=self._write_failed, args=(topic, exc), daemon=True).start()

    def _raw_stage(self, f: _Frame) -> _Frame:
        h_rgb, h_ir = make_header(f.stamp, f.rgb_frame), make_header(f.stamp, f.ir_frame)
        ir_info = camera_info_message(f.ir_model, h_ir)
        self._send(self.pub_info['rgb'], CAMERA_INFO, camera_info_message(f.rgb_model, h_rgb))
        self._send(self.pub_img['rgb'], IMAGE, image_message(f.rgb, 'rgb8', h_rgb))
        self._send(self.pub_info['ir'], CAMERA_INFO, ir_info)
        self._send(self.pub_img['ir'], IMAGE, image_message(f.ir, f.ir_encoding, h_ir))
        self._send(self.pub_info['speckle'], CAMERA_INFO, ir_info)
        self._send(self.pub_img['speckle'], IMAGE,
                   image_message(f.speckle, f.ir_encoding, h_ir))
        for s in ('rgb', 'ir', 'speckle'):
            self.diag_out[s].tick(f.stamp)
        self.diag_depth.tick_input()
        self.published['raw'] += 1
        return f

    def _depth_stage(self, f: _Frame) -> _Frame:
        if f.depth_mm is not None:  # the module's own depth (depth.source: device)
            self._publish_depth(f)
            return f
        stage = self.depth_stage
        h, w = f.speckle.shape[:2]
        if stage is None or stage.reference is None or stage.reference.shape != (h, w):
            if self.projector is None or self.reference is None:
                raise StereofasError('expected a projector calibration and reference, got'
                                     ' none (see the log; call depth/reload_reference)')
            ref, _ = reference_for_size(self.projector, self.reference, w, h)
            stage = self.depth_stage = self._new_depth_stage(self.projector, ref)
        with self.diag.stage('depth', stream='depth/image_raw'):
            f.depth_mm = stage.depth_mm(f.ir_model, f.speckle)
        self._publish_depth(f)
        return f

    def _publish_depth(self, f: _Frame) -> None:
        assert f.depth_mm is not None
        h_ir = make_header(f.stamp, f.ir_frame)
        self._send(self.pub_depth, IMAGE, image_message(f.depth_mm, DEPTH_ENCODING, h_ir))
        self._send(self.pub_depth_info, CAMERA_INFO, camera_info_message(f.ir_model, h_ir))
        self.diag_depth.tick(f.stamp)
        self.diag_aligned.tick_input()
        self.published['depth'] += 1

    def _align_stage(self, f: _Frame) -> None:
        assert f.depth_mm is not None
        stage = self.align_stage
        with self.diag.stage('align', stream='aligned/depth/image_raw'):
            out = stage.run(f.depth_mm, f.ir, f.rgb, f.ir_model, f.rgb_model, self.extrinsics)
        if stage.rebuilt:
            self.get_logger().info('calibration changed: alignment rebuilt')
        h = make_header(f.stamp, f.rgb_frame)
        self._send(self.pub_aligned['depth'], IMAGE,
                   image_message(out.depth_mm, DEPTH_ENCODING, h))
        self._send(self.pub_aligned['ir'], IMAGE, image_message(out.ir, f.ir_encoding, h))
        self._send(self.pub_aligned['rgbi'], IMAGE, image_message(out.rgbi, RGBI_ENCODING, h))
        self._send(self.pub_aligned_info, CAMERA_INFO, camera_info_message(f.rgb_model, h))
        if self.pub_points.get_subscription_count() > 0:
            cloud = pack_point_cloud(point_cloud(out.depth_mm, f.rgb_model), f.rgb, out.ir)
            self.pub_points.publish(point_cloud_to_msg(cloud, POINT_FIELDS, stamp=f.stamp,
                                                       frame_id=f.rgb_frame))
        self.diag_aligned.tick(f.stamp)
        self.published['aligned'] += 1

    def _queue_depth(self, stage: str) -> int:
        return self.stages.depths()[stage]

    def _on_diagnostics(self, data: bytes) -> None:
        """/diagnostics of every node go into the session too (as session_recorder does)."""
        rec = self.recording
        if rec is not None:
            try:
                rec.write(DIAGNOSTICS_TOPIC, DIAGNOSTICS, data)
            except StereofasError as exc:  # stopped under us: the session is complete
                self.get_logger().debug(f'not recorded on {DIAGNOSTICS_TOPIC}: {exc}')

    def _on_stage_error(self, stage: str, exc: BaseException) -> None:
        self.get_logger().error(f'{stage}: frame dropped: {exc}', throttle_duration_sec=2.0)

    # -- depth calibration and parameters --------------------------------------------------

    def matcher_config(self) -> MatcherConfig:
        return stage_from_params(MatcherConfig, self.p, exclude=NOT_NODE_PARAMS)

    def _new_depth_stage(self, projector: Projector, reference: np.ndarray
                         ) -> DepthStage | RemoteDepthStage:
        if 'depth' in self.processes:
            return RemoteDepthStage(self.processes['depth'], projector, reference,
                                    self.matcher_config(), int(self.p['opencv_threads']))
        return DepthStage(projector, reference, self.matcher_config())

    def _new_align_stage(self, params: AlignParams) -> AlignStage | RemoteAlignStage:
        if 'align' in self.processes:
            return RemoteAlignStage(self.processes['align'], params,
                                    int(self.p['opencv_threads']))
        return AlignStage(params)

    def load_reference(self, values: dict[str, Any] | None = None) -> str:
        """(Re)load projector and reference; on failure keep what was loaded before."""
        p = values or self.p
        try:
            proj, ref = load_depth_calibration(*(p[n] for n in DEPTH_FILES))
        except StereofasError as exc:
            msg = f'reference not (re)loaded: {exc}'
            self.get_logger().error(msg)
            return msg
        self.projector, self.reference, self.depth_stage = proj, ref, None
        return f'reference loaded: {proj.reference}, baseline {proj.baseline_m} m, z0' \
               f' {proj.z0_m} m'

    def _on_reload(self, _req: Any, resp: Any) -> Any:
        before = self.projector
        resp.message = self.load_reference()
        resp.success = self.projector is not before
        return resp

    def _on_extrinsics(self, msg: TransformStamped) -> None:
        refused = self._newest.offer(msg)
        if refused:
            self.get_logger().error(refused, throttle_duration_sec=5.0)
        self.extrinsics = self._newest.value or self.extrinsics

    def _on_set_own_parameters(self, params: list[Any]) -> Any:
        result = check_update(OWN_BY_NAME, params)
        own = {p.name: p.value for p in params if p.name in OWN_BY_NAME}
        if not result.successful or not own:
            return result
        if self.recording is not None and any(n in METADATA or n == 'output_dir'
                                              for n in own):
            result.successful = False
            result.reason = 'stop the session before changing its metadata or output_dir'
            return result
        new = {**self.p, **own}
        try:
            config = stage_from_params(MatcherConfig, new, exclude=NOT_NODE_PARAMS)
            align = stage_from_params(AlignParams, new)
            align.validate()
        except StereofasError as exc:
            result.successful, result.reason = False, str(exc)
            return result
        if any(n in DEPTH_FILES for n in own):
            before = self.projector
            msg = self.load_reference(new)
            if self.projector is before:
                result.successful, result.reason = False, msg
                return result
        self.p.update(own)
        if self.depth_stage is not None and self.depth_stage.config != config:
            self.depth_stage = None
        if align != self.align_stage.params:
            self.align_stage = self._new_align_stage(align)
        return result

    # -- recording ------------------------------------------------------------------------

    def pipeline_params(self) -> dict[str, Any]:
        return {'depth': {**vars(self.matcher_config())},
                'align': {**vars(stage_from_params(AlignParams, self.p))}}

    def _describe_session(self, writer: SessionWriter) -> None:
        writer.set_pipeline(self.pipeline_params(),
                            f'the acquisition node {self.get_fully_qualified_name()}')
        # which frames and which depth: the matcher's parameters above apply only to
        # software depth (the module's own depth is what the device computed)
        writer.update(source={'kind': self.p['source'], 'depth': self.p['depth.source'],
                              **({'playback_file': self.p['orbbec.playback_file']}
                                 if self.p['orbbec.playback_file'] else {})})

    def start(self) -> tuple[bool, str]:
        if self.recording is not None:
            return False, f'already recording into {self.recording.folder}'
        try:
            writer, bag = open_session({**self.p, 'calibration.rig_dir': self.calibration_dir},
                                       self._describe_session)
        except (StereofasError, OSError) as exc:
            return False, f'cannot start a session: {exc}'
        rec = InProcessRecording(writer, bag, self.stage_drops(), self._on_write_error,
                                 self.p['outage.periods'], self._on_outage)
        ext = serialize_message(transform_from_extrinsics(self.extrinsics,
                                                          stamp=max(self._newest.stamp, 0)))
        # queued: a failed write of it ends the session as any other (_on_write_error)
        rec.write(self.pub_ext.topic_name, TRANSFORM, ext, latched=True)
        self.recording = rec
        return True, f'recording into {writer.folder}'

    def stop(self, reason: str | None = None) -> tuple[bool, str]:
        """End the session; ``reason``: why it ended by itself (a write failed), kept in
        session.yaml as ``stop_reason``."""
        with self._stop_lock:
            rec, self.recording = self.recording, None
        if rec is None:
            return False, 'not recording'
        return rec.finish(self.stage_drops(), reason)

    def _on_outage(self, gap: Outage) -> None:  # a gap is data: logged, kept in session.yaml
        self.get_logger().warning(gap.describe())

    def _write_failed(self, topic: str, exc: BaseException) -> None:
        """The session ends at a failed write, with what was written kept (``stereofas bag
        repair`` if the bag could not be closed); later failures of the same session are
        the same event."""
        if self.recording is None:
            return
        reason = f'write failed on {topic}: {exc}'
        ok, msg = self.stop(reason)
        if ok or msg != 'not recording':
            self.get_logger().error(f'recording stopped: {reason}'
                                    + ('' if ok else f'; {msg}'))

    def stage_drops(self) -> dict[str, int]:
        """Frames dropped so far before each output group: a frame dropped at the depth
        stage has raw images but no depth nor aligned ones."""
        s = self.stages.stats
        raw = s['raw'].dropped + s['raw'].failed
        depth = raw + s['depth'].dropped + s['depth'].failed
        return {'raw': raw, 'depth': depth,
                'aligned': depth + s['align'].dropped + s['align'].failed}

    def _on_start(self, _req: Any, resp: Any) -> Any:
        resp.success, resp.message = self.start()
        return resp

    def _on_stop(self, _req: Any, resp: Any) -> Any:
        resp.success, resp.message = self.stop()
        return resp

    def close(self) -> None:
        super().close()  # no more captures
        self.stages.close()
        for process in self.processes.values():
            process.close()
        if self.recording is not None:
            ok, msg = self.stop()
            (self.get_logger().info if ok else self.get_logger().error)(msg)


def main(args: list[str] | None = None) -> int:
    from stereofas_ros.nodes.camera_driver import SPECS as DRIVER_SPECS

    return run_node(Acquisition, 'acquisition', __doc__.split('\n')[0],
                    [*DRIVER_SPECS, *OWN_SPECS], args)


if __name__ == '__main__':
    raise SystemExit(main())
