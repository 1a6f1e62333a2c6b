"""speckle_depth: depth from the speckle image by SAD block matching against the reference.

Monocular (default): subscribes ``speckle/image_raw`` + ``speckle/camera_info``, matches each
frame against the reference speckle image recorded at z0 and publishes ``depth/image_raw``
(16UC1 mm, 0 = invalid) + ``depth/camera_info`` with the input's stamp and frame, using
z = z0 / (1 + z0 d / (f b)). Binocular: ``left/`` and ``right/`` rectified IR images,
z = f B / (d + doffs). Service ``depth/reload_reference`` re-reads the reference file.

The reference must be of the speckle stream's size. For a stream of another size than the
reference file (IR 1280x800, the sensor's, with the shipped 640x400 reference) the node uses
the file beside it named ``<stem>_<W>x<H>.png`` (config/rig ships ``reference_1280x800.png``,
the synthetic camera's at sensor resolution); without one it says so (no depth) rather than
match against a reference of the wrong scale.
"""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image
from std_srvs.srv import Trigger

from stereofas_ros.camera import Projector
from stereofas_ros.contract import DEPTH_ENCODING, SPECKLE_ENCODINGS
from stereofas_ros.depth import MatcherConfig
from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline import (
    DepthStage,
    image_array,
    load_depth_calibration,
    make_synchronizer,
    reference_for_size,
)
from stereofas_ros.ros.conversions import model_from_camera_info, numpy_to_image, stamp_to_ns
from stereofas_ros.ros.diagnostics import DiagnosticsPublisher, diagnostics_params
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

# The matcher's parameters (pipeline.params): declared there, mapped here. 'prefilter' and
# 'subpixel' are not node parameters (the live matcher always normalises and refines).
NOT_NODE_PARAMS = ('prefilter', 'subpixel')
MATCHER_SPECS = stage_params(MatcherConfig, exclude=NOT_NODE_PARAMS)
SPECS = [
    Param('mode', 'monocular', 'monocular (speckle vs reference) or binocular (left/right)',
          read_only=True, choices=('monocular', 'binocular')),
    Param('projector_file', '', 'projector YAML (baseline, z0, reference); empty: the'
          ' default rig one', read_only=True),
    Param('reference', '', 'reference speckle PNG; empty: the one the projector YAML names.'
          ' Changing it reloads'),
    Param('baseline_m', 0.0, 'projector (or stereo) baseline, m, signed; 0: from the YAML',
          range=(-1.0, 1.0)),
    Param('z0_m', 0.0, 'reference plane distance, m; 0: from the YAML', range=(0.0, 10.0)),
    Param('doffs', 0.0, 'binocular: cx_right - cx_left, px', range=(-1000.0, 1000.0)),
    Param('opencv_threads', 1, 'OpenCV threads of this process (0: OpenCV default). The'
          ' matcher makes many short calls that threads do not shorten, so 1 saves CPU',
          read_only=True, range=(0, 64)),
    *MATCHER_SPECS,
    *qos_params('qos', 'reliable'),
    *qos_params('sub_qos', 'best_effort', depth=2),
    max_image_size_param(),
    *diagnostics_params(),
]
SPEC_BY_NAME = {p.name: p for p in SPECS}


class SpeckleDepthNode(Node):
    """The depth node; see the module docstring."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault('namespace', 'camera')
        super().__init__('speckle_depth', **kwargs)
        self.p = declare(self, SPECS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self.p['opencv_threads']:
            import cv2

            cv2.setNumThreads(int(self.p['opencv_threads']))
        self.mono = self.p['mode'] == 'monocular'
        self.projector: Projector | None = None
        self.reference: np.ndarray | None = None
        self._sized: dict[tuple[int, int], np.ndarray] = {}  # references of other sizes
        self.stage: DepthStage | None = None
        self.published = 0
        self.rejected = 0
        self._load_reference()
        streams = ('img', 'info') if self.mono else ('left', 'info', 'right')
        self.sync = make_synchronizer(streams, queue_size=4)
        sub_qos = make_qos(self.p['sub_qos.reliability'], self.p['sub_qos.depth'])
        first = 'speckle' if self.mono else 'left'
        self.create_subscription(Image, f'{first}/image_raw',
                                 lambda m: self._push(streams[0], m), sub_qos)
        self.create_subscription(CameraInfo, f'{first}/camera_info',
                                 lambda m: self._push('info', m), sub_qos)
        if not self.mono:
            self.create_subscription(Image, 'right/image_raw',
                                     lambda m: self._push('right', m), sub_qos)
        qos = make_qos(self.p['qos.reliability'], self.p['qos.depth'])
        self.pub = self.create_publisher(Image, 'depth/image_raw', qos)
        self.pub_info = self.create_publisher(CameraInfo, 'depth/camera_info', qos)
        self.create_service(Trigger, 'depth/reload_reference', self._on_reload)
        # /diagnostics: expected rate = the input's; drops = unpaired inputs + failed frames
        self.diag = DiagnosticsPublisher.from_params(self, self.p)
        self.diag_out = self.diag.stream(
            'depth/image_raw', dropped=lambda: max(self.sync.dropped.values()) + self.rejected)
        self.diag.set_queue('sync', lambda: max(self.sync.pending.values()), 'depth/image_raw')

    # -- set-up ---------------------------------------------------------------------------

    def _load_reference(self) -> str:
        """(Re)load projector and reference; on failure keep what was loaded before."""
        try:
            proj, ref = load_depth_calibration(self.p['projector_file'], self.p['reference'],
                                               self.p['baseline_m'], self.p['z0_m'], self.mono)
        except StereofasError as exc:
            msg = f'reference not (re)loaded: {exc}'
            self.get_logger().error(msg)
            return msg
        self.projector, self.reference = proj, ref
        self._sized = {}
        self.stage = None  # rebuilt on the next frame
        return f'reference loaded: {proj.reference or "binocular"}, baseline' \
               f' {proj.baseline_m} m, z0 {proj.z0_m} m'

    def config(self) -> MatcherConfig:
        """The matcher parameters now in force."""
        return stage_from_params(MatcherConfig, self.p, exclude=NOT_NODE_PARAMS)

    def _reference_for(self, width: int, height: int) -> np.ndarray | None:
        """The reference of a width x height stream (None in binocular mode)."""
        ref = self.reference
        if ref is None or ref.shape == (height, width):
            return ref
        if (width, height) in self._sized:
            return self._sized[(width, height)]
        assert self.projector is not None
        img, sized = reference_for_size(self.projector, ref, width, height)
        self.get_logger().info(f'speckle stream {width}x{height}: reference {sized}')
        self._sized[(width, height)] = img
        return img

    def _build(self, width: int, height: int) -> DepthStage:
        """The stage for a width x height stream (kept while the size stays)."""
        if self.projector is None:
            raise StereofasError('expected a projector calibration and reference, got none'
                                 ' (see the log at start-up; call depth/reload_reference)')
        ref = self._reference_for(width, height)
        if self.stage is None or self.stage.reference is not ref:
            self.stage = DepthStage(self.projector, ref, self.config(), float(self.p['doffs']))
        return self.stage

    # -- callbacks ------------------------------------------------------------------------

    def _push(self, stream: str, msg) -> None:
        if stream in ('img', 'left'):
            self.diag_out.tick_input()
        sets = self.sync.push(stream, stamp_to_ns(msg.header.stamp), msg)
        reset = self.sync.take_reset()
        if reset is not None:  # a replay looped or a source restarted: one line per reset
            self.get_logger().warning(reset.describe())
        for synced in sets:
            try:
                self._process(dict(synced.items))
            except StereofasError as exc:
                self.rejected += 1
                self.get_logger().warning(f'no depth for this frame: {exc}',
                                          throttle_duration_sec=2.0)

    def _process(self, items: dict) -> None:
        info: CameraInfo = items['info']
        first = items['img'] if self.mono else items['left']
        bound = self.p['max_image_size']  # both checked before the stage allocates anything
        model = model_from_camera_info(info, 'ir', bound)
        image = image_array(first, SPECKLE_ENCODINGS, 'image_raw', bound)
        stage = self._build(first.width, first.height)
        right = None if self.mono else image_array(items['right'], SPECKLE_ENCODINGS,
                                                   'right/image_raw', bound)
        with self.diag.stage('depth', 'depth/image_raw'):
            result = stage.run(model, image, right)
        header = first.header
        self.pub.publish(numpy_to_image(result.depth_mm, DEPTH_ENCODING, stamp=header.stamp,
                                        frame_id=header.frame_id))
        info.header = header
        self.pub_info.publish(info)
        self.published += 1
        self.diag_out.tick(stamp_to_ns(header.stamp))

    def _on_reload(self, _req, resp):
        before = self.projector
        resp.message = self._load_reference()
        resp.success = self.projector is not before
        return resp

    def _on_set_parameters(self, params):
        result = check_update(SPEC_BY_NAME, params)
        if not result.successful:
            return result
        new = {**self.p, **{p.name: p.value for p in params if p.name in SPEC_BY_NAME}}
        try:
            stage_from_params(MatcherConfig, new, exclude=NOT_NODE_PARAMS)
        except StereofasError as exc:
            result.successful, result.reason = False, str(exc)
            return result
        old, self.p = self.p, new
        if any(p.name in ('reference', 'baseline_m', 'z0_m') for p in params):
            before = self.projector
            msg = self._load_reference()
            if self.projector is before:
                self.p = old
                result.successful, result.reason = False, msg
                return result
        self.stage = None
        return result


def main(args: list[str] | None = None) -> int:
    return run_node(SpeckleDepthNode, 'speckle_depth', __doc__.split('\n')[0], SPECS, args)


if __name__ == '__main__':
    raise SystemExit(main())
