"""d2c_aligner: depth and IR registered to the RGB camera, RGB+IR960 image, point cloud.

Subscribes ``depth/``, ``ir/`` and ``rgb/`` ``image_raw`` + ``camera_info`` and
``extrinsics/ir_to_rgb`` (or reads ``extrinsics.file``); pairs frames by exact stamp (or
approximately, within ``sync.slop``) and publishes ``aligned/depth/image_raw`` (16UC1 mm),
``aligned/ir/image_raw``, ``aligned/rgbi/image_raw`` (8UC4: R, G, B, IR960),
``aligned/camera_info`` and ``aligned/points`` (only while someone subscribes), all with the
input stamp in the RGB optical frame.
"""

from __future__ import annotations

from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, PointCloud2

from stereofas_ros.align import POINT_FIELDS, pack_point_cloud
from stereofas_ros.camera import Extrinsics, load_extrinsics
from stereofas_ros.contract import (
    DEPTH_ENCODING,
    DEPTH_ENCODINGS,
    IR_ENCODINGS,
    RGB_ENCODINGS,
    RGBI_ENCODING,
)
from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline import AlignParams, AlignStage, image_array, make_synchronizer, rgb8
from stereofas_ros.ros.conversions import (
    camera_info_from_model,
    model_from_camera_info,
    numpy_to_image,
    point_cloud_to_msg,
    stamp_to_ns,
)
from stereofas_ros.ros.diagnostics import DiagnosticsPublisher, diagnostics_params
from stereofas_ros.ros.newest_extrinsics import NewestExtrinsics
from stereofas_ros.ros.params import (
    Param,
    check_update,
    declare,
    make_qos,
    max_image_size_param,
    qos_params,
)
from stereofas_ros.ros.runner import run_node
from stereofas_ros.ros.stage_params import stage_from_params, stage_params

IMAGES = ('depth', 'ir', 'rgb')
# Each frame is paired with the camera_info of the same capture (they share its stamp).
STREAMS = ('depth', 'depth_info', 'ir', 'rgb', 'rgb_info')
DIAG_STREAM = 'aligned/depth/image_raw'  # the /diagnostics status of the aligned/* set

SPECS = [
    Param('sync.slop', 0.0, 'pairing tolerance (s); 0: exact stamps (one capture, one stamp)',
          read_only=True, range=(0.0, 1.0)),
    Param('sync.queue_size', 10, 'frames kept per stream while pairing', read_only=True,
          range=(1, 100)),
    Param('extrinsics.file', '', 'T_rgb_from_ir YAML; empty: the extrinsics/ir_to_rgb topic',
          read_only=True),
    *stage_params(AlignParams),
    max_image_size_param(),
    *qos_params('qos', 'reliable'),
    *qos_params('sub_qos', 'best_effort'),
    *diagnostics_params(),
]
SPEC_BY_NAME = {p.name: p for p in SPECS}


class D2CAligner(Node):
    """The aligner node; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'camera')
        super().__init__('d2c_aligner', **kwargs)
        self.p = declare(self, SPECS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.sync = make_synchronizer(STREAMS, self.p['sync.queue_size'], self.p['sync.slop'])
        self.extrinsics: Extrinsics | None = None
        self._newest = NewestExtrinsics()
        self.stage = AlignStage(self.params())
        self.published = 0
        self.rejected = 0
        if self.p['extrinsics.file']:
            try:
                self.extrinsics = load_extrinsics(self.p['extrinsics.file'])
            except StereofasError as exc:
                self.get_logger().error(f'{exc}; waiting for extrinsics/ir_to_rgb instead')
        sub_qos = make_qos(self.p['sub_qos.reliability'], self.p['sub_qos.depth'])
        for s in IMAGES:
            self.create_subscription(Image, f'{s}/image_raw',
                                     lambda m, s=s: self._on_message(s, m), sub_qos)
        for s in ('depth', 'rgb'):
            self.create_subscription(CameraInfo, f'{s}/camera_info',
                                     lambda m, s=s: self._on_message(f'{s}_info', m), sub_qos)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.create_subscription(TransformStamped, 'extrinsics/ir_to_rgb', self._on_extrinsics,
                                 latched)
        qos = make_qos(self.p['qos.reliability'], self.p['qos.depth'])
        self.pub = {name: self.create_publisher(Image, f'aligned/{name}/image_raw', qos)
                    for name in ('depth', 'ir', 'rgbi')}
        self.pub_info = self.create_publisher(CameraInfo, 'aligned/camera_info', qos)
        self.pub_points = self.create_publisher(PointCloud2, 'aligned/points', qos)
        # /diagnostics: expected rate = rgb's; drops = frames the synchroniser lost + failed
        self.diag = DiagnosticsPublisher.from_params(self, self.p)
        self.diag_out = self.diag.stream(
            DIAG_STREAM, dropped=lambda: max(self.sync.dropped.values()) + self.rejected)
        self.diag.set_queue('sync', lambda: max(self.sync.pending.values()), DIAG_STREAM)

    # -- callbacks ------------------------------------------------------------------------

    def _on_extrinsics(self, msg: TransformStamped) -> None:
        if self.p['extrinsics.file'] and self.extrinsics is not None:
            return
        refused = self._newest.offer(msg)
        if refused:
            self.get_logger().error(refused, throttle_duration_sec=5.0)
        self.extrinsics = self._newest.value or self.extrinsics

    def _on_message(self, stream: str, msg: Image | CameraInfo) -> None:
        if stream == 'rgb':
            self.diag_out.tick_input()
        sets = self.sync.push(stream, stamp_to_ns(msg.header.stamp), msg)
        reset = self.sync.take_reset()
        if reset is not None:  # a replay looped or a source restarted: one line per reset
            self.get_logger().warning(reset.describe())
        for synced in sets:
            try:
                self._process(**synced.items)
            except StereofasError as exc:
                self.rejected += 1
                self.get_logger().error(f'frame dropped: {exc}', throttle_duration_sec=2.0)

    def params(self) -> AlignParams:
        """The alignment parameters now in force."""
        return stage_from_params(AlignParams, self.p)

    def _process(self, depth: Image, depth_info: CameraInfo, ir: Image, rgb: Image,
                 rgb_info: CameraInfo) -> None:
        if self.extrinsics is None:
            raise StereofasError('expected extrinsics (topic extrinsics/ir_to_rgb or'
                                 ' extrinsics.file), got none yet')
        bound = self.p['max_image_size']  # all checked before the alignment allocates
        ir_model = model_from_camera_info(depth_info, 'depth', bound)
        rgb_model = model_from_camera_info(rgb_info, 'rgb', bound)
        depth_img = image_array(depth, DEPTH_ENCODINGS, 'depth/image_raw', bound)
        ir_img = image_array(ir, IR_ENCODINGS, 'ir/image_raw', bound)
        rgb_img = rgb8(image_array(rgb, RGB_ENCODINGS, 'rgb/image_raw', bound), rgb.encoding)
        if self.stage.prepare(ir_model, rgb_model, self.extrinsics):
            self.get_logger().info('calibration changed: alignment rebuilt')
        with self.diag.stage('align', DIAG_STREAM):
            out = self.stage.run(depth_img, ir_img, rgb_img, ir_model, rgb_model,
                                 self.extrinsics)
        stamp, frame = rgb.header.stamp, rgb.header.frame_id
        self.pub['depth'].publish(numpy_to_image(out.depth_mm, DEPTH_ENCODING, stamp=stamp,
                                                 frame_id=frame))
        self.pub['ir'].publish(numpy_to_image(out.ir, ir.encoding, stamp=stamp, frame_id=frame))
        self.pub['rgbi'].publish(numpy_to_image(out.rgbi, RGBI_ENCODING, stamp=stamp,
                                                frame_id=frame))
        self.pub_info.publish(camera_info_from_model(rgb_model, stamp=stamp, frame_id=frame))
        if self.pub_points.get_subscription_count() > 0:
            assert self.stage.aligner is not None
            cloud = pack_point_cloud(self.stage.aligner.point_cloud(out.alignment), rgb_img,
                                     out.ir)
            self.pub_points.publish(point_cloud_to_msg(cloud, POINT_FIELDS, stamp=stamp,
                                                       frame_id=frame))
        self.published += 1
        self.diag_out.tick(stamp_to_ns(stamp))

    def _on_set_parameters(self, params):
        result = check_update(SPEC_BY_NAME, params)
        if not result.successful:
            return result
        new = {**self.p, **{p.name: p.value for p in params if p.name in SPEC_BY_NAME}}
        try:
            stage = AlignStage(stage_from_params(AlignParams, new))
        except StereofasError as exc:
            result.successful, result.reason = False, str(exc)
            return result
        self.p, self.stage = new, stage
        return result

    @property
    def dropped(self) -> dict[str, int]:
        """Frames that found no partner within the slop, per stream."""
        return self.sync.dropped


def main(args: list[str] | None = None) -> int:
    return run_node(D2CAligner, 'd2c_aligner', __doc__.split('\n')[0], SPECS, args)


if __name__ == '__main__':
    raise SystemExit(main())
