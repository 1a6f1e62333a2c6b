"""calibration_service: Zhang calibration of the IR and RGB cameras and their extrinsics, and
the speckle reference capture, as services.

Services (std_srvs/Trigger): ``calibration/capture`` (the next synchronised RGB + IR pair;
kept if the board is found in both and the images have the size of the views kept so far),
``calibration/calibrate`` (mono + stereo, with the distortion ``model``; pushes the result
to the driver through ``ir/set_camera_info`` and ``rgb/set_camera_info``, then writes the
YAMLs and publishes ``extrinsics/ir_to_rgb``), ``calibration/reset`` and
``calibration/capture_reference`` (averages N speckle frames of a wall at z0 into the
reference image and writes the projector YAML). A calibration that fails its quality gates
leaves every file as it was.

The reference is labelled with the distance of the wall it was taken of. When the driver
(``driver_node``) runs the synthetic camera, its wall's ``synthetic.distance_m`` is that
distance: it labels the reference, and a ``reference.z0_m`` that disagrees with it (or a
synthetic scene that is no wall) is refused. Otherwise the label is ``reference.z0_m`` or the
projector YAML's z0, and the reply says the wall must stand there.

The push is all or nothing (``ros.driver_calibration``): both calibrations are first checked
as the driver checks them, and the driver's calibrations in force are remembered from
``ir/camera_info`` and ``rgb/camera_info``. If the driver refuses the second (or the files
cannot be written), the first is pushed back to the previous calibration, nothing is written
to ``output_dir``, and the reply says what was applied, refused and restored.
"""

from __future__ import annotations

import os
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

from geometry_msgs.msg import TransformStamped
from rcl_interfaces.srv import GetParameters
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from stereofas_ros.calibration import (
    BoardKind,
    LensModel,
    QualityGates,
    calibrate_views,
    calibration_problems,
    make_board,
    points_coverage,
    write_calibration,
)
from stereofas_ros.camera import default_rig_dir, load_projector
from stereofas_ros.depth import build_reference, save_projector_calibration
from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline import ExactSynchronizer
from stereofas_ros.ros.conversions import image_to_numpy, stamp_to_ns, transform_from_extrinsics
from stereofas_ros.ros.driver_calibration import DriverCalibration
from stereofas_ros.ros.params import Param, check_update, declare, make_qos, qos_params
from stereofas_ros.ros.runner import run_node
from stereofas_ros.ros.waiter import Waiter

SPECS = [
    Param('board', 'circles', "board type (circles: the paper's ring board)",
          choices=tuple(b.value for b in BoardKind)),
    Param('board_cols', 7, 'OpenCV pattern columns (circles per row, inner corners)',
          range=(2, 50)),
    Param('board_rows', 6, 'OpenCV pattern rows', range=(2, 50)),
    Param('board_spacing_m', 0.03, 'circle / square spacing (m)', range=(0.001, 1.0)),
    Param('board_ring', True, 'circles are rings (the paper board)'),
    Param('min_views', 10, 'views a calibration needs (quality gate)', range=(3, 1000)),
    Param('max_rms_px', 1.0, 'largest accepted reprojection RMS (px)', range=(0.01, 10.0)),
    Param('model', 'auto', 'distortion model: auto (chosen by the leave-one-view-out error),'
          ' k1k2, k1k2p, full, rational', choices=('auto', *(m.value for m in LensModel))),
    Param('force', False, 'write even a calibration that fails its gates (keeps .bak)'),
    Param('output_dir', '', 'where calibrations are written; empty:'
          ' $ROS_HOME/stereofas_calibration'),
    Param('push_to_driver', True, 'push new intrinsics to the driver (set_camera_info)'),
    Param('timeout_s', 5.0, 'wait for frames / the driver at most this long (s)',
          range=(0.1, 120.0)),
    Param('reference.frames', 30, 'speckle frames averaged into the reference', range=(1, 1000)),
    Param('reference.z0_m', 0.0, 'distance of the wall for the reference (m); 0: the'
          " synthetic driver's wall distance, else the projector YAML z0", range=(0.0, 10.0)),
    Param('driver_node', 'camera_driver', 'the driver node (relative to the namespace) whose'
          ' synthetic wall distance labels the reference', read_only=True),
    Param('projector_file', '', 'projector YAML giving the baseline; empty: the default rig',
          read_only=True),
    *qos_params('sub_qos', 'best_effort', depth=5),
]
SPEC_BY_NAME = {p.name: p for p in SPECS}
STREAMS = ('ir', 'rgb')  # the order of the pushes to the driver
WALL_TOLERANCE_M = 1e-3  # reference.z0_m and the synthetic wall agree within this
WALL_PARAMS = ('source', 'synthetic.scene', 'synthetic.distance_m')  # of the driver


def reference_z0(requested_m: float, projector_z0_m: float, wall_m: float | None
                 ) -> tuple[float, str]:
    """The z0 (m) that labels a speckle reference, and where it comes from (for the reply).

    requested_m: the ``reference.z0_m`` parameter (0: not set); projector_z0_m: the projector
    YAML's z0; wall_m: the distance of the wall that the synthetic camera shows (None: not
    known, e.g. a real camera). Raises :class:`StereofasError` if ``requested_m`` and the
    wall disagree.
    """
    if wall_m is None:
        if requested_m:
            return requested_m, 'reference.z0_m: the wall must stand at this distance'
        return projector_z0_m, ("the projector YAML's z0: the wall must stand at this distance"
                                " (or set reference.z0_m to the wall's)")
    if requested_m and abs(requested_m - wall_m) > WALL_TOLERANCE_M:
        raise StereofasError(
            f'expected the wall at reference.z0_m = {requested_m:g} m, got the synthetic wall'
            f' at synthetic.distance_m = {wall_m:g} m: set one to the other')
    return wall_m, "the synthetic wall's distance, the driver's synthetic.distance_m"
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class CalibrationService(Node):
    """The calibration node; see the module docstring.

    Services block while they wait for frames or the driver, so the node needs a
    multi-threaded executor (``multithreaded``; ``main`` uses one): frames and client answers
    arrive in a reentrant group, services run one at a time in their own group.
    """

    multithreaded = True

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'camera')
        super().__init__('calibration_service', **kwargs)
        self.p = declare(self, SPECS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.views: list[tuple] = []  # (ir Detection, rgb Detection)
        self.sizes: dict[str, tuple[int, int]] = {}
        self._lock = threading.Lock()
        self._pair_waiters: list[Waiter] = []
        self._speckle: list = []
        self._speckle_want = 0
        self._speckle_done: Waiter | None = None
        self.sync = ExactSynchronizer(('ir', 'rgb'), queue_size=4)
        data = ReentrantCallbackGroup()
        services = MutuallyExclusiveCallbackGroup()
        qos = make_qos(self.p['sub_qos.reliability'], self.p['sub_qos.depth'])
        for s in ('ir', 'rgb'):
            self.create_subscription(Image, f'{s}/image_raw', lambda m, s=s: self._on_image(s, m),
                                     qos, callback_group=data)
        self.create_subscription(Image, 'speckle/image_raw', self._on_speckle, qos,
                                 callback_group=data)
        for s in STREAMS:
            self.create_subscription(CameraInfo, f'{s}/camera_info',
                                     lambda m, s=s: self._on_camera_info(s, m), qos,
                                     callback_group=data)
        self.pub_ext = self.create_publisher(TransformStamped, 'extrinsics/ir_to_rgb', LATCHED)
        self.driver = DriverCalibration(self, STREAMS, data, lambda: self.p['timeout_s'])
        self.driver_params: Any = self.create_client(
            GetParameters, f'{self.p["driver_node"]}/get_parameters', callback_group=data)
        for name, cb in (('capture', self._on_capture), ('calibrate', self._on_calibrate),
                         ('reset', self._on_reset),
                         ('capture_reference', self._on_capture_reference)):
            self.create_service(Trigger, f'calibration/{name}', cb, callback_group=services)

    # -- helpers --------------------------------------------------------------------------

    @property
    def output_dir(self) -> Path:
        if self.p['output_dir']:
            return Path(self.p['output_dir']).expanduser()
        return Path(os.environ.get('ROS_HOME', Path.home() / '.ros')) / 'stereofas_calibration'

    def board(self):
        return make_board(self.p['board'], self.p['board_cols'], self.p['board_rows'],
                          self.p['board_spacing_m'],
                          ring=self.p['board_ring'] and self.p['board'] == 'circles')

    # -- subscriptions --------------------------------------------------------------------

    def _on_image(self, stream: str, msg: Image) -> None:
        with self._lock:
            synced = self.sync.push(stream, stamp_to_ns(msg.header.stamp), msg)
            reset = self.sync.take_reset()
            if reset is not None:
                self.get_logger().warning(reset.describe())
            if not synced:
                return
            waiters, self._pair_waiters = self._pair_waiters, []
        for w in waiters:
            w.set((synced[-1].items['ir'], synced[-1].items['rgb']))

    def _on_camera_info(self, stream: str, msg: CameraInfo) -> None:
        self.driver.note(stream, msg)

    def _on_speckle(self, msg: Image) -> None:
        with self._lock:
            done = self._speckle_done
            if done is None:
                return
            try:
                img = image_to_numpy(msg, ('mono8', 'mono16', '8UC1', '16UC1')).copy()
            except StereofasError as exc:
                done.set(f'speckle frame refused: {exc}')
                return
            self._speckle.append(img)
            if len(self._speckle) >= self._speckle_want:
                done.set(self._speckle)

    # -- services -------------------------------------------------------------------------

    def _on_capture(self, _req, resp):
        waiter = Waiter()
        with self._lock:
            self._pair_waiters.append(waiter)
        got = waiter.wait(float(self.p['timeout_s']))
        if got is None:
            with self._lock:
                if waiter in self._pair_waiters:
                    self._pair_waiters.remove(waiter)
            resp.success = False
            resp.message = (f'capture failed: no synchronised IR + RGB pair within'
                            f' {self.p["timeout_s"]:g} s')
            return resp
        try:
            board = self.board()
            images = {s: image_to_numpy(msg) for s, msg in zip(('ir', 'rgb'), got, strict=True)}
        except StereofasError as exc:
            resp.success, resp.message = False, f'capture failed: {exc}'
            return resp
        sizes = {s: (img.shape[1], img.shape[0]) for s, img in images.items()}
        changed = [f'{s} {sizes[s][0]}x{sizes[s][1]}, the earlier views'
                   f' {self.sizes[s][0]}x{self.sizes[s][1]}' for s in sizes
                   if self.views and self.sizes.get(s) != sizes[s]]
        if changed:
            resp.success = False
            resp.message = (f'capture refused: expected the size of the earlier views, got'
                            f' {"; ".join(changed)} (calibration/reset to start over at the new'
                            f' size); {len(self.views)} views kept')
            return resp
        try:
            found = {s: board.detect(img) for s, img in images.items()}
        except StereofasError as exc:
            resp.success, resp.message = False, f'capture failed: {exc}'
            return resp
        missing = [f'{s}: {d.reason}' for s, d in found.items() if not d.ok]
        if missing:
            resp.success = False
            resp.message = f'board not found ({"; ".join(missing)}); {len(self.views)} views kept'
            return resp
        self.sizes = sizes
        self.views.append((found['ir'], found['rgb']))
        cover = {s: points_coverage([v[i].points for v in self.views], self.sizes[s])[0]
                 for i, s in enumerate(('ir', 'rgb'))}
        resp.success = True
        resp.message = (f'{len(self.views)} views kept; coverage ir {cover["ir"]:.0%},'
                        f' rgb {cover["rgb"]:.0%}')
        return resp

    def _on_calibrate(self, _req, resp):
        try:
            gates = replace(QualityGates(), min_views=int(self.p['min_views']),
                            max_rms=float(self.p['max_rms_px']))
            results = calibrate_views([v[0] for v in self.views], [v[1] for v in self.views],
                                      names=('ir', 'rgb'),
                                      image_sizes=(self.sizes.get('ir'), self.sizes.get('rgb')),
                                      gates=gates, model=self.p['model'])
            problems = calibration_problems(self.output_dir, results)
            if problems and not self.p['force']:
                raise StereofasError('refused, nothing written: ' + '; '.join(problems))
        except StereofasError as exc:
            resp.success, resp.message = False, f'calibration failed: {exc}'
            return resp
        cams = results.cameras
        previous: dict[str, CameraInfo] = {}
        if self.p['push_to_driver']:
            failure, previous = self.driver.push(cams, str(self.output_dir))
            if failure:
                resp.success, resp.message = False, failure
                return resp
        try:
            paths = write_calibration(self.output_dir, results, force=bool(self.p['force']))
        except (StereofasError, OSError) as exc:
            resp.success = False
            resp.message = (f'calibration not written: {exc}'
                            + self.driver.restore(list(previous), previous))
            return resp
        stereo = results.stereo
        if stereo is None:  # calibrate_views always pairs the two cameras here
            raise StereofasError('expected a stereo calibration of ir and rgb, got none')
        ext = stereo.T_second_from_first
        self.pub_ext.publish(transform_from_extrinsics(
            ext, stamp=self.get_clock().now().nanoseconds))
        m = results.mono
        resp.success = True
        views = {s: f'{m[s].views} views, model {m[s].model.model.value}' for s in STREAMS}
        resp.message = (f'ir rms {m["ir"].rms:.3f} px ({views["ir"]}), rgb rms'
                        f' {m["rgb"].rms:.3f} px ({views["rgb"]}), stereo rms'
                        f' {stereo.rms:.3f} px; wrote '
                        + ', '.join(str(p) for p in paths.values()))
        for w in [f'{s}: {w}' for s in STREAMS for w in m[s].warnings]:
            self.get_logger().warning(f'calibration: {w}')
        return resp

    def _on_reset(self, _req, resp):
        n = len(self.views)
        self.views.clear()
        resp.success, resp.message = True, f'{n} views dropped'
        return resp

    def _driver_wall(self) -> float | None:
        """The distance (m) of the wall that the driver's synthetic camera shows; None if the
        driver is not synthetic or does not answer. Raises :class:`StereofasError` if its
        synthetic scene is not a wall."""
        client, timeout = self.driver_params, float(self.p['timeout_s'])
        if not client.wait_for_service(timeout_sec=min(2.0, timeout)):
            return None
        waiter = Waiter()
        client.call_async(GetParameters.Request(names=list(WALL_PARAMS))).add_done_callback(
            lambda f: waiter.set(f.result()))
        answer = waiter.wait(timeout)
        if answer is None or len(answer.values) != len(WALL_PARAMS):
            return None
        source, scene, distance = (parameter_value_to_python(v) for v in answer.values)
        if source != 'synthetic' or distance is None:
            return None
        if scene != 'plane':
            driver = self.resolve_service_name(client.srv_name).rsplit('/', 1)[0]
            raise StereofasError(f"expected the synthetic camera to show a wall (scene 'plane'),"
                                 f' got scene {scene!r}: set synthetic.scene:=plane on {driver}')
        return float(distance)  # type: ignore[arg-type]  # a double parameter of the driver

    def _on_capture_reference(self, _req, resp):
        try:
            proj = load_projector(self.p['projector_file']
                                  or default_rig_dir() / 'projector.yaml')
        except StereofasError as exc:
            resp.success, resp.message = False, f'no projector calibration: {exc}'
            return resp
        try:
            z0, why_z0 = reference_z0(float(self.p['reference.z0_m']), proj.z0_m,
                                      self._driver_wall())
        except StereofasError as exc:
            resp.success, resp.message = False, f'reference not captured: {exc}'
            return resp
        proj = replace(proj, z0_m=z0)
        want = int(self.p['reference.frames'])
        with self._lock:
            self._speckle, self._speckle_want = [], want
            self._speckle_done = done = Waiter()
        frames = done.wait(float(self.p['timeout_s']) + want / 5.0)
        with self._lock:
            self._speckle_done = None
        if not isinstance(frames, list):
            why = frames or f'fewer than {want} speckle frames in time'
            resp.success, resp.message = False, f'reference not captured: {why}'
            return resp
        try:
            ref = build_reference(frames)
            path = self.output_dir / 'projector.yaml'
            save_projector_calibration(path, replace(proj, reference=''), ref)
        except (StereofasError, OSError) as exc:
            resp.success, resp.message = False, f'reference not written: {exc}'
            return resp
        resp.success = True
        resp.message = (f'reference from {len(frames)} frames at z0 = {proj.z0_m:g} m'
                        f' ({why_z0}) written to {path} (and reference.png beside it)')
        return resp

    def _on_set_parameters(self, params):
        result = check_update(SPEC_BY_NAME, params)
        if result.successful:
            self.p.update({p.name: p.value for p in params if p.name in SPEC_BY_NAME})
        return result


def main(args: list[str] | None = None) -> int:
    return run_node(CalibrationService, 'calibration_service', __doc__.split('\n')[0], SPECS,
                    args)


if __name__ == '__main__':
    raise SystemExit(main())
