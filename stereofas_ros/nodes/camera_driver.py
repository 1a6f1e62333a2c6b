"""camera_driver: RGB, 960 nm IR and speckle images with one stamp per capture.

Publishes (relative to the node namespace, default ``/camera``) ``rgb/``, ``ir/`` and
``speckle/`` ``image_raw`` + ``camera_info``, and ``extrinsics/ir_to_rgb`` (latched); with
``depth.source: device`` also the module's own depth on ``depth/image_raw`` (16UC1 mm) +
``depth/camera_info`` (source orbbec). Serves
``rgb/set_camera_info`` and ``ir/set_camera_info``, which validate the request, write the
camera's YAML atomically (the previous file kept as ``.bak``) and apply from the next frame.
A request without R (all zeros, as a monocular calibration may send) stores R = identity, as
one without P stores [K | 0]; an R that is not a rotation is refused.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial

from geometry_msgs.msg import TransformStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from sensor_msgs.srv import SetCameraInfo
from std_srvs.srv import SetBool

from stereofas_ros.camera import (
    CameraModel,
    default_rig_dir,
    load_rig,
    save_camera_model,
)
from stereofas_ros.contract import DEPTH_ENCODING
from stereofas_ros.errors import ConfigError, DeviceError, StereofasError
from stereofas_ros.pipeline import ir_pixels
from stereofas_ros.ros.camera_info_files import accepted_model, info_path, starting_model
from stereofas_ros.ros.conversions import (
    camera_info_from_model,
    numpy_to_image,
    transform_from_extrinsics,
)
from stereofas_ros.ros.device_sources import (
    DEVICE_SPECS,
    device_rig,
    open_opencv,
    open_orbbec,
    rig_folder,
)
from stereofas_ros.ros.diagnostics import DiagnosticsPublisher, diagnostics_params
from stereofas_ros.ros.params import Param, check_update, declare, make_qos, qos_params
from stereofas_ros.ros.runner import run_node
from stereofas_ros.sources import (
    Capture,
    DeviceClock,
    FrameSource,
    Material,
    OrbbecSource,
    SceneKind,
    SyntheticConfig,
    SyntheticSource,
)
from stereofas_ros.sources.orbbec import import_sdk

STREAMS = ('rgb', 'ir')
SOURCES = ('synthetic', 'opencv', 'orbbec')


def _path_check(value: str) -> str | None:
    return None if not value or not value.startswith('package://') else (
        'expected a file path or file:// URL, got a package:// URL')


SPECS = [
    Param('source', 'synthetic', 'frame source', read_only=True, choices=SOURCES),
    Param('fps', 30.0, 'capture rate (Hz)', range=(0.1, 120.0)),
    Param('rgb.width', 640, 'RGB stream width (px)', read_only=True, range=(16, 8192)),
    Param('rgb.height', 480, 'RGB stream height (px)', read_only=True, range=(16, 8192)),
    Param('ir.width', 640, 'IR / speckle stream width (px)', read_only=True, range=(16, 8192)),
    Param('ir.height', 400, 'IR / speckle stream height (px)', read_only=True,
          range=(16, 8192)),
    Param('ir.encoding', 'mono8', 'IR and speckle encoding (mono16: 10-bit values)',
          choices=('mono8', 'mono16')),
    Param('rgb.frame_id', 'camera_rgb_optical_frame', 'RGB optical frame', read_only=True),
    Param('ir.frame_id', 'camera_ir_optical_frame', 'IR optical frame', read_only=True),
    Param('camera_name', 'stereofas', 'prefix of the calibration file names', read_only=True),
    Param('calibration.rig_dir', '', 'rig folder (ir/rgb/extrinsics/projector YAML); empty:'
          ' the shipped default (the paper module)', read_only=True),
    Param('rgb.camera_info_url', '', 'RGB calibration YAML, read at start and written by'
          ' rgb/set_camera_info; empty: $ROS_HOME/camera_info/<camera_name>_rgb.yaml',
          read_only=True, check=_path_check),
    Param('ir.camera_info_url', '', 'IR calibration YAML (as rgb.camera_info_url)',
          read_only=True, check=_path_check),
    Param('synthetic.material', 'live', 'presentation in front of the synthetic camera',
          choices=tuple(m.value for m in Material)),
    Param('synthetic.scene', 'face', 'synthetic scene', choices=tuple(s.value for s in SceneKind)),
    Param('synthetic.distance_m', 0.5, 'distance of the face / sheet / wall (m)',
          range=(0.15, 5.0)),
    Param('synthetic.seed', 0, 'random seed (noise, generated pattern)', read_only=True,
          range=(0, 2**31 - 1)),
    Param('synthetic.motion', True, 'slight head motion over time'),
    Param('synthetic.loop_frames', 0, 'render this many frames once and play them in a loop'
          " (0: render every frame; a loop shows the pipeline's cost without the render's)",
          read_only=True, range=(0, 3000)),
    Param('synthetic.pattern', 'astra', "projector dot pattern: 'astra', 'random' or a PNG"
          ' path', read_only=True),
    Param('synthetic.board', 'circles', "scene 'board': board type (circles = the paper's ring"
          ' board)', read_only=True, choices=('circles', 'acircles', 'chessboard', 'charuco')),
    Param('synthetic.board_cols', 7, "scene 'board': OpenCV pattern columns", read_only=True,
          range=(2, 50)),
    Param('synthetic.board_rows', 6, "scene 'board': OpenCV pattern rows", read_only=True,
          range=(2, 50)),
    Param('synthetic.board_spacing_m', 0.03, "scene 'board': spacing (m)", read_only=True,
          range=(0.001, 1.0)),
    *DEVICE_SPECS,
    *qos_params('qos', 'reliable'),
    *diagnostics_params(),
]
SPEC_BY_NAME = {p.name: p for p in SPECS}
LIVE_SYNTHETIC = ('synthetic.material', 'synthetic.scene', 'synthetic.distance_m',
                  'synthetic.motion')


class CameraDriver(Node):
    """The driver node; see the module docstring."""

    NAME = 'camera_driver'
    # A subclass's own parameters, declared with the driver's (the one-process acquisition).
    EXTRA_SPECS: tuple[Param, ...] = ()

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'camera')
        super().__init__(self.NAME, **kwargs)
        self.p = declare(self, [*SPECS, *self.EXTRA_SPECS])
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self.p['depth.source'] == 'device' and self.p['source'] != 'orbbec':
            raise ConfigError(f"expected source 'orbbec' with depth.source 'device' (the"
                              f" module's own depth), got source {self.p['source']!r}")
        self._sizes = {'rgb': (self.p['rgb.width'], self.p['rgb.height']),
                       'ir': (self.p['ir.width'], self.p['ir.height'])}
        # None while no source is open (opening failed, or a reopen after a live change
        # failed): source_error says why, and every tick reports it.
        self.source: FrameSource | None = None
        self.source_error = ''
        self.device_clock: DeviceClock | None = None
        rig_dir = self.p['calibration.rig_dir'] or str(default_rig_dir())
        rig = load_rig(rig_dir).at_resolution(self._sizes['ir'], self._sizes['rgb'])
        if self.p['source'] == 'orbbec':
            rig = self._open_device(rig)
        self._info_paths = {s: info_path(self.p[f'{s}.camera_info_url'], self.p['camera_name'], s)
                            for s in STREAMS}
        self.models: dict[str, CameraModel] = {
            s: starting_model(self._info_paths[s], getattr(rig, s), s, self._sizes[s],
                              self.get_logger()) for s in STREAMS}
        # The synthetic camera renders with the rig it was built with (the "physical" module);
        # calibrations pushed later change what is published, as with a real sensor.
        self.rig = replace(rig, rgb=self.models['rgb'], ir=self.models['ir'])
        # The rig files a session copies: the device's calibration written out, when it came
        # from the device.
        self.calibration_dir = self.p['calibration.rig_dir'] or str(default_rig_dir())
        self._factory_files = None
        if isinstance(self.source, OrbbecSource) and not self.p['calibration.rig_dir']:
            self._factory_files = rig_folder(self.rig)
            self.calibration_dir = self._factory_files.name
        # Synthetic head-motion time of frame 0; moved on an fps change so that the motion
        # stays continuous (frame i is at motion_offset_s + i / fps).
        self.motion_offset_s = 0.0
        if self.p['source'] != 'orbbec':
            self.source = self._make_source()
        self.index = 0
        self.errors = 0
        qos = make_qos(self.p['qos.reliability'], self.p['qos.depth'])
        self.pub_img = {s: self.create_publisher(Image, f'{s}/image_raw', qos)
                        for s in ('rgb', 'ir', 'speckle')}
        self.pub_info = {s: self.create_publisher(CameraInfo, f'{s}/camera_info', qos)
                         for s in ('rgb', 'ir', 'speckle')}
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub_ext = self.create_publisher(TransformStamped, 'extrinsics/ir_to_rgb', latched)
        self.pub_depth = self.pub_depth_info = None
        if self.p['depth.source'] == 'device':
            self.pub_depth = self.create_publisher(Image, 'depth/image_raw', qos)
            self.pub_depth_info = self.create_publisher(CameraInfo, 'depth/camera_info', qos)
        if self.p['source'] == 'orbbec':
            self.create_service(SetBool, 'laser/set', self._on_set_laser)
        for s in STREAMS:
            self.create_service(SetCameraInfo, f'{s}/set_camera_info',
                                partial(self._on_set_camera_info, s))
        self._publish_extrinsics()
        # /diagnostics: capture-to-publish latency, expected rate fps, failed grabs as drops
        self.diag = DiagnosticsPublisher.from_params(self, self.p)
        self.diag_out = {s: self.diag.stream(f'{s}/image_raw', lambda: self.p['fps'],
                                             lambda: self.errors)
                         for s in ('rgb', 'ir', 'speckle')}
        self.timer = self.create_timer(1.0 / self.p['fps'], self._on_timer)
        self.get_logger().info(
            f'{self.p["source"]} source: rgb {self._sizes["rgb"]}, ir {self._sizes["ir"]} at'
            f' {self.p["fps"]:g} Hz; calibration {self._info_paths["rgb"]},'
            f' {self._info_paths["ir"]}')

    # -- set-up ---------------------------------------------------------------------------

    def _synthetic_config(self) -> SyntheticConfig:
        return SyntheticConfig(
            material=Material(self.p['synthetic.material']),
            scene=SceneKind(self.p['synthetic.scene']),
            distance_m=float(self.p['synthetic.distance_m']),
            seed=int(self.p['synthetic.seed']),
            fps=float(self.p['fps']),
            motion=bool(self.p['synthetic.motion']),
            time_offset_s=self.motion_offset_s,
            pattern=self.p['synthetic.pattern'],
            board=self.p['synthetic.board'],
            board_cols=int(self.p['synthetic.board_cols']),
            board_rows=int(self.p['synthetic.board_rows']),
            board_spacing_m=float(self.p['synthetic.board_spacing_m']),
        )

    def _open_device(self, rig):
        """Open the Orbbec source first (its sizes and factory calibration; the rig's
        calibration only with calibration.rig_dir). One that cannot be opened leaves the node
        running without a source, saying why."""
        import_sdk()  # without the SDK the node cannot start: one line says how to install it
        try:
            self.source = self._make_source()
        except DeviceError as exc:
            self.source_error = str(exc)
            self.get_logger().error(f'no orbbec source: {exc}')
            return rig
        assert isinstance(self.source, OrbbecSource)
        rig, notes = device_rig(self.source, rig, factory=not self.p['calibration.rig_dir'])
        self._sizes = self.source.sizes()
        for note in notes:
            self.get_logger().warning(note)
        return rig

    def _make_source(self) -> FrameSource:
        if self.p['source'] == 'orbbec':
            source, self.device_clock = open_orbbec(self.p, self._sizes)
            return source
        if self.p['source'] == 'opencv':
            cv_source, self.device_clock = open_opencv(self.p, self._sizes,
                                                       self.get_logger().warning)
            return cv_source
        return SyntheticSource(self.rig, self._synthetic_config(),
                               int(self.p['synthetic.loop_frames']))

    def _publish_extrinsics(self) -> None:
        ext = replace(self.rig.T_rgb_from_ir, parent=self.p['rgb.frame_id'],
                      child=self.p['ir.frame_id'])
        self.pub_ext.publish(transform_from_extrinsics(ext, stamp=self.get_clock().now()
                                                       .nanoseconds))

    # -- callbacks ------------------------------------------------------------------------

    def _on_timer(self) -> None:
        if self.source is None:
            self.errors += 1
            self.get_logger().error(
                f'no frame: no source is open ({self.source_error}); '
                + ('restart the node to open it again' if self.p['source'] == 'orbbec' else
                   'set fps or a synthetic.* parameter to reopen it'),
                throttle_duration_sec=2.0)
            return
        try:
            cap = self.source.grab(self.index)
        except StereofasError as exc:
            self.errors += 1
            self.get_logger().error(f'no frame: {exc}', throttle_duration_sec=2.0)
            return
        stamp = self.get_clock().now().nanoseconds
        if cap.device_time_ns is not None and self.device_clock is not None:
            stamp = self.device_clock.stamp(cap.device_time_ns, stamp)
        self.index += 1
        self._publish(cap, stamp)

    def _publish(self, cap: Capture, stamp: int) -> None:
        ir_enc = self.p['ir.encoding']
        frames = {'rgb': self.p['rgb.frame_id'], 'ir': self.p['ir.frame_id']}
        infos = {s: camera_info_from_model(self.models[s], stamp=stamp, frame_id=frames[s])
                 for s in STREAMS}
        images = {
            'rgb': numpy_to_image(cap.rgb, 'rgb8', stamp=stamp, frame_id=frames['rgb']),
            'ir': numpy_to_image(ir_pixels(cap.ir, ir_enc), ir_enc, stamp=stamp,
                                 frame_id=frames['ir']),
            'speckle': numpy_to_image(ir_pixels(cap.speckle, ir_enc), ir_enc, stamp=stamp,
                                      frame_id=frames['ir']),
        }
        for s in ('rgb', 'ir', 'speckle'):
            self.pub_info[s].publish(infos['ir' if s == 'speckle' else s])
            self.pub_img[s].publish(images[s])
            self.diag_out[s].tick(stamp)
        if self.pub_depth is not None and self.pub_depth_info is not None \
                and cap.depth_mm is not None:
            # the module's depth is registered to its IR sensor: the IR model and frame
            self.pub_depth_info.publish(infos['ir'])
            self.pub_depth.publish(numpy_to_image(cap.depth_mm, DEPTH_ENCODING, stamp=stamp,
                                                  frame_id=frames['ir']))

    def _on_set_laser(self, req, resp):
        source = self.source
        reason = ('no source is open' if source is None
                  else source.set_laser(bool(req.data)))  # type: ignore[attr-defined]
        resp.success = not reason
        resp.message = (f'laser/set refused: {reason}' if reason
                        else f'laser {"on" if req.data else "off"}')
        (self.get_logger().info if resp.success else self.get_logger().warning)(resp.message)
        return resp

    def _on_set_camera_info(self, stream: str, req, resp):
        try:
            model = accepted_model(req.camera_info, f'{self.p["camera_name"]}_{stream}',
                                   stream, self._sizes[stream])
            path = save_camera_model(self._info_paths[stream], model)
        except (StereofasError, OSError) as exc:
            resp.success = False
            resp.status_message = f'{stream}/set_camera_info refused: {exc}'
            self.get_logger().warning(resp.status_message)
            return resp
        self.models[stream] = model
        resp.success = True
        resp.status_message = f'{stream} calibration written to {path}'
        self.get_logger().info(resp.status_message)
        return resp

    def _on_set_parameters(self, params):
        result = check_update(SPEC_BY_NAME, params)
        if not result.successful:
            return result
        changed = {p.name: p.value for p in params if p.name in SPEC_BY_NAME}
        if not changed:
            return result
        if self.p['source'] != 'synthetic' and any(k in changed for k in LIVE_SYNTHETIC):
            result.successful = False
            result.reason = 'synthetic.* parameters apply to the synthetic source only'
            return result
        new = {**self.p, **changed}
        if any(k in changed for k in LIVE_SYNTHETIC) or (
                'fps' in changed and self.p['source'] != 'orbbec'):  # orbbec: the device paces
            reason = self._reopen_source(new)
            if reason:
                result.successful = False
                result.reason = reason
                return result
        self.p = new
        if 'fps' in changed:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / float(new['fps']), self._on_timer)
        return result

    def _reopen_source(self, new: dict) -> str:
        """Close the source, then open one with the parameters ``new`` (a device must be
        released before it is opened again). Returns '' on success, else why it failed: then
        the previous parameters' source is reopened, or, if that fails too, the driver runs
        without a source (``self.source`` None, ``self.source_error`` set) until a later
        change reopens one."""
        old_p, old_offset = self.p, self.motion_offset_s
        if float(new['fps']) != float(old_p['fps']):
            # Keep the motion time of the frame due next: offset + i / fps is unchanged at i.
            self.motion_offset_s = old_offset + self.index * (
                1.0 / float(old_p['fps']) - 1.0 / float(new['fps']))
        if self.source is not None:
            self.source.close()
        self.source = None
        self.p = new
        try:
            self.source = self._make_source()
            self.source_error = ''
            return ''
        except StereofasError as exc:
            reason = f'could not open the {new["source"]} source with the new parameters: {exc}'
        self.p, self.motion_offset_s = old_p, old_offset
        try:
            self.source = self._make_source()
            self.source_error = ''
            reason += '; the previous settings are in use again'
        except StereofasError as exc:
            self.source_error = f'reopening with the previous settings failed: {exc}'
            reason += f'; {self.source_error}; no frames until a parameter change reopens it'
        self.get_logger().error(reason)
        return reason

    def close(self) -> None:
        if self.source is not None:
            self.source.close()
            self.source = None
        if self._factory_files is not None:
            self._factory_files.cleanup()


def main(args: list[str] | None = None) -> int:
    return run_node(CameraDriver, 'camera_driver', __doc__.split('\n')[0], SPECS, args)


if __name__ == '__main__':
    raise SystemExit(main())
