"""Depth and D2C of one frame, on the pipeline's stages, the live nodes' way."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from stereofas_ros.align import make_rgbi
from stereofas_ros.camera import CameraModel, camera_model_from_info
from stereofas_ros.contract import (
    CAMERA_INFO,
    DEPTH_ENCODING,
    DEPTH_ENCODINGS,
    IR_ENCODINGS,
    RGB_ENCODINGS,
    RGBI_ENCODING,
    RGBI_ENCODINGS,
    SPECKLE_ENCODINGS,
    topic_type,
)
from stereofas_ros.errors import StereofasError
from stereofas_ros.offline.calibration import OfflineCalibration
from stereofas_ros.offline.frames import Frame
from stereofas_ros.offline.messages import (
    camera_info_message,
    decode,
    image_message,
    with_header,
)
from stereofas_ros.pipeline import AlignStage, DepthStage, PipelineParams, image_array, rgb8


@dataclass
class FrameResult:
    """What one frame gave.

    arrays (``arrays`` mode): rgb (Hc, Wc, 3) uint8 RGB; ir (H, W) and speckle (IR frame);
    depth (H, W) uint16 mm (IR frame); aligned_depth (Hc, Wc) uint16 mm, aligned_ir, rgbi
    (Hc, Wc, 4) uint8 (R, G, B, IR960); each present when the frame allowed it.
    messages (``bag`` mode): relative topic -> serialized output message.
    png (``export`` mode): name (rgb, ir, depth, rgbi, ...) -> PNG bytes.
    depth_source / aligned_source: 'computed', 'recorded' or '' (none).
    problems: why something was not computed (as the nodes would log it).
    """

    index: int
    stamp_ns: int
    log_ns: int
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    messages: dict[str, bytes] = field(default_factory=dict)
    png: dict[str, bytes] = field(default_factory=dict)
    depth_source: str = ''
    aligned_source: str = ''
    problems: list[str] = field(default_factory=list)


EXPORT_IMAGES = ('rgb', 'ir', 'depth', 'rgbi')


EXPORT_RAW_IMAGES = ('ir_raw', 'speckle_raw', 'depth_raw')


def encode_png(img: np.ndarray, color: bool = False) -> bytes:
    if color:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
    ok, buf = cv2.imencode('.png', img)
    if not ok:
        raise StereofasError(f'expected to encode a PNG of {img.dtype} {img.shape}, got a'
                             ' failure')
    return buf.tobytes()


class FrameProcessor:
    """Depth and D2C of frames on the pipeline's stages (``pipeline.DepthStage``,
    ``pipeline.AlignStage``), with the stage parameters ``params``: the live nodes' calls,
    so the outputs are the nodes' outputs. One per process; the stages rebuild their matcher
    and aligner only when the calibration of a frame changes."""

    def __init__(self, calibration: OfflineCalibration, params: PipelineParams | None = None,
                 recompute: bool = True, raw_exports: bool = False) -> None:
        self.cal = calibration
        self.params = params or PipelineParams()
        self.recompute = recompute
        self.raw_exports = raw_exports
        self._depth_stage = DepthStage(calibration.projector, calibration.reference,
                                       self.params.depth)
        self._align_stage = AlignStage(self.params.align)

    # -- the stages ---------------------------------------------------------------------

    def _model(self, info_msg: Any | None, fallback: CameraModel | None, size: tuple[int, int],
               name: str) -> CameraModel:
        if self.cal.use_camera_info and info_msg is not None:
            return camera_model_from_info(info_msg, name)
        if fallback is None:
            raise StereofasError(f'expected a {name} camera_info or calibration, got none')
        return replace(fallback.scaled(*size), name=name)

    def _depth(self, msgs: Mapping[str, Any], res: FrameResult) -> tuple[Any, Any, CameraModel,
                                                                      np.ndarray] | None:
        """(depth header, depth camera_info message or None, IR model, depth mm) or None."""
        speckle = msgs.get('speckle/image_raw')
        if speckle is not None and (self.recompute or 'depth/image_raw' not in msgs):
            info = msgs.get('speckle/camera_info')
            if info is None and self.cal.use_camera_info and self.cal.ir is None:
                raise StereofasError('expected speckle/camera_info for this frame, got none')
            img = image_array(speckle, SPECKLE_ENCODINGS, 'speckle/image_raw')
            model = self._model(info, self.cal.ir, (img.shape[1], img.shape[0]), 'ir')
            depth = self._depth_stage.run(model, img).depth_mm
            res.depth_source = 'computed'
            res.arrays['speckle'] = img
            use_info = info if self.cal.use_camera_info else None
            return speckle.header, use_info, model, depth
        rec = msgs.get('depth/image_raw')
        if rec is None:
            return None
        depth = image_array(rec, DEPTH_ENCODINGS, 'depth/image_raw')
        info = msgs.get('depth/camera_info')
        model = self._model(info, self.cal.ir, (depth.shape[1], depth.shape[0]), 'ir')
        res.depth_source = 'recorded'
        return rec.header, info, model, depth

    def _aligned_recorded(self, msgs: Mapping[str, Any], res: FrameResult) -> bool:
        if self.recompute or 'aligned/depth/image_raw' not in msgs:
            return False
        res.arrays['aligned_depth'] = image_array(msgs['aligned/depth/image_raw'],
                                                  DEPTH_ENCODINGS, 'aligned/depth/image_raw')
        if 'aligned/ir/image_raw' in msgs:
            res.arrays['aligned_ir'] = image_array(msgs['aligned/ir/image_raw'], IR_ENCODINGS,
                                                   'aligned/ir/image_raw')
        if 'aligned/rgbi/image_raw' in msgs:
            rgbi = image_array(msgs['aligned/rgbi/image_raw'], RGBI_ENCODINGS,
                               'aligned/rgbi/image_raw')
            res.arrays['rgbi'] = rgbi
            res.arrays.setdefault('aligned_ir', rgbi[..., 3])
        elif 'rgb' in res.arrays and 'aligned_ir' in res.arrays:
            ir = res.arrays['aligned_ir']
            bits = 8 if ir.dtype == np.uint8 else self.params.align.ir_bits
            res.arrays['rgbi'] = make_rgbi(res.arrays['rgb'], ir, bits)
        res.aligned_source = 'recorded'
        return True

    def _align(self, msgs: Mapping[str, Any], depth: tuple[Any, Any, CameraModel, np.ndarray],
               res: FrameResult) -> tuple[Any, str, CameraModel]:
        """Aligned depth, IR and RGBI into ``res.arrays``; returns what the output messages
        need: (the RGB image's header, the IR encoding, the RGB model)."""
        _, _, ir_model, depth_mm = depth
        rgb_msg, ir_msg = msgs.get('rgb/image_raw'), msgs.get('ir/image_raw')
        if rgb_msg is None or ir_msg is None:
            raise StereofasError(f'expected rgb and ir images for this frame, got'
                                 f' {"no rgb" if rgb_msg is None else "no ir"}')
        ext = self.cal.T_rgb_from_ir
        if ext is None:
            raise StereofasError('expected extrinsics, got none')
        rgb_img = res.arrays['rgb']
        rgb_model = self._model(msgs.get('rgb/camera_info'), self.cal.rgb,
                                (rgb_img.shape[1], rgb_img.shape[0]), 'rgb')
        out = self._align_stage.run(depth_mm, res.arrays['ir'], rgb_img, ir_model, rgb_model,
                                    ext)
        res.arrays.update(aligned_depth=out.depth_mm, aligned_ir=out.ir, rgbi=out.rgbi)
        res.aligned_source = 'computed'
        return rgb_msg.header, ir_msg.encoding, rgb_model

    # -- a frame --------------------------------------------------------------------------

    def run(self, frame: Frame, mode: str) -> FrameResult:
        """mode: 'bag' (output messages), 'export' (PNGs) or 'arrays'."""
        res = FrameResult(frame.index, frame.stamp_ns, frame.log_ns)
        msgs: dict[str, Any] = {}
        for rel, raw in frame.messages.items():
            try:
                msgs[rel] = decode(raw, topic_type(rel))
            except Exception as exc:  # noqa: BLE001 - an undecodable message: skip it
                res.problems.append(f'{rel}: expected a {topic_type(rel)}, got an undecodable'
                                    f' message ({type(exc).__name__}: {exc})')
        try:
            if 'rgb/image_raw' in msgs:
                rgb_msg = msgs['rgb/image_raw']
                res.arrays['rgb'] = rgb8(image_array(rgb_msg, RGB_ENCODINGS, 'rgb/image_raw'),
                                         rgb_msg.encoding)
            if 'ir/image_raw' in msgs:
                res.arrays['ir'] = image_array(msgs['ir/image_raw'], IR_ENCODINGS,
                                               'ir/image_raw')
        except StereofasError as exc:
            res.problems.append(str(exc))
        depth = None
        try:
            depth = self._depth(msgs, res)
        except StereofasError as exc:
            res.problems.append(f'no depth: {exc}')
        if depth is not None:
            res.arrays['depth'] = depth[3]
            if mode == 'bag' and res.depth_source == 'computed':
                header, info, model = depth[0], depth[1], depth[2]
                res.messages['depth/image_raw'] = image_message(depth[3], DEPTH_ENCODING,
                                                                header)
                res.messages['depth/camera_info'] = (
                    with_header(info, header, CAMERA_INFO) if info is not None
                    else camera_info_message(model, header))
        out = None
        try:
            if not self._aligned_recorded(msgs, res) and depth is not None:
                out = self._align(msgs, depth, res)
        except StereofasError as exc:
            res.problems.append(f'no alignment: {exc}')
        if out is not None and mode == 'bag':
            header, ir_encoding, rgb_model = out
            a = res.arrays
            res.messages['aligned/depth/image_raw'] = image_message(a['aligned_depth'],
                                                                    DEPTH_ENCODING, header)
            res.messages['aligned/ir/image_raw'] = image_message(a['aligned_ir'], ir_encoding,
                                                                 header)
            res.messages['aligned/rgbi/image_raw'] = image_message(a['rgbi'], RGBI_ENCODING,
                                                                   header)
            res.messages['aligned/camera_info'] = camera_info_message(rgb_model, header)
        if mode == 'export':
            res.png = self._pngs(res.arrays)
        if mode != 'arrays':
            res.arrays = {}
        return res

    def _pngs(self, a: Mapping[str, np.ndarray]) -> dict[str, bytes]:
        out = {}
        if 'rgb' in a:
            out['rgb'] = encode_png(a['rgb'], color=True)
        if 'aligned_ir' in a:
            out['ir'] = encode_png(a['aligned_ir'])
        if 'aligned_depth' in a:
            out['depth'] = encode_png(a['aligned_depth'])
        if 'rgbi' in a:
            out['rgbi'] = encode_png(a['rgbi'], color=True)
        if self.raw_exports:
            for name, key in (('ir_raw', 'ir'), ('speckle_raw', 'speckle'), ('depth_raw',
                                                                            'depth')):
                if key in a:
                    out[name] = encode_png(a[key])
        return out
