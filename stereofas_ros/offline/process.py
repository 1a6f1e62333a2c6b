"""Offline work on recorded sessions, without a ROS graph: the frames of a bag grouped by
capture stamp, depth and D2C per frame computed exactly as the ``speckle_depth`` and
``d2c_aligner`` nodes compute them, and the messages those nodes publish.

Pure: rosbags and its typestore decode and encode the ``sensor_msgs`` messages; no rclpy, no
``*_msgs`` packages.

Equal to the live nodes. For one frame the nodes do: depth = ``SpeckleDepth(fx of the
speckle camera_info, projector, reference, MatcherConfig()).compute(speckle)``, published as
``depth/image_raw`` (16UC1) with the speckle image's header and ``depth/camera_info`` = the
speckle camera_info with that header; then ``DepthToColor(model of depth/camera_info, model of
rgb/camera_info, T_rgb_from_ir, D2COptions())``: aligned depth, the IR registered through the
same mapping (the IR image's encoding), ``make_rgbi`` (a mono16 IR holds 10 significant bits)
and the RGB camera's camera_info, all with the RGB image's header. :class:`FrameProcessor`
makes the same calls with the same parameters, so its outputs are the nodes' outputs.

Calibration (:func:`resolve_calibration`). By default, as live: camera models from each
frame's camera_info; extrinsics and projector from the session's ``calibration/`` folder
(the bag's ``extrinsics/ir_to_rgb`` topic, then the shipped rig, where the session has none);
the reference image named by the session's ``projector.yaml``, or the shipped rig's when the
session did not keep it. With a calibration folder (a rig: ``ir.yaml``, ``rgb.yaml``,
``extrinsics.yaml``, ``projector.yaml`` + its reference) everything comes from that folder,
the camera models scaled to the stream sizes as ``camera_driver`` does.

Parallel work (:class:`FramePool`): frames go, as the serialized messages they are, to worker
processes that each build their matcher and aligner once; results come back in order, with
a bounded number of frames in flight.
"""

from __future__ import annotations

import bisect
import csv
import math
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from datetime import datetime, timezone
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stereofas_ros.align import D2COptions, DepthToColor, align_frame, make_rgbi
from stereofas_ros.bag import BagPlayback, BagWriter, default_typestore, make_qos
from stereofas_ros.camera import (
    RIG_FILES,
    CameraModel,
    Extrinsics,
    Projector,
    camera_model_from_info,
    default_rig_dir,
    load_camera_model,
    load_extrinsics,
    load_projector,
    quaternion_from_matrix,
    save_extrinsics,
    save_projector,
)
from stereofas_ros.contract import (
    ALIGNED_TOPICS,
    CALIBRATION_DIR,
    CAMERA_INFO,
    DEPTH_ENCODINGS,
    DEPTH_TOPICS,
    DIR_MODE,
    EXTRINSICS_TOPIC,
    FILE_MODE,
    FRAME_TOPICS,
    IMAGE,
    IR_BITS,
    IR_ENCODINGS,
    KNOWN_TOPICS,
    POINTS_TOPIC,
    RAW_TOPICS,
    RGB_ENCODINGS,
    SESSION_KEY,
    SESSION_YAML,
    SPECKLE_ENCODINGS,
    TRANSFORM,
)
from stereofas_ros.depth import MatcherConfig, SpeckleDepth, load_reference_png
from stereofas_ros.errors import BagError, CalibrationError, SessionError, StereofasError
from stereofas_ros.session import (
    SessionMetadata,
    copy_calibration,
    read_session_yaml,
    write_session_yaml,
)

_PIXEL = {'rgb8': (np.uint8, 3), 'bgr8': (np.uint8, 3), 'rgba8': (np.uint8, 4),
          'bgra8': (np.uint8, 4), '8UC4': (np.uint8, 4), 'mono8': (np.uint8, 1),
          '8UC1': (np.uint8, 1), 'mono16': (np.uint16, 1), '16UC1': (np.uint16, 1)}
_HOST_BIG = sys.byteorder == 'big'
MAX_PENDING_FRAMES = 32
SLOT_BYTES = 32 << 20  # a frame's messages and results, to and from a worker (see _Slots)


def _msgtype(rel: str) -> str:
    return IMAGE if rel.endswith('image_raw') else CAMERA_INFO


# ------------------------------------------------------------------------ topic names

def camera_topics(topics: Mapping[str, str], namespace: str | None = None) -> dict[str, str]:
    """Relative name (``rgb/image_raw`` ...) -> the bag's topic, for one camera namespace.

    topics: the bag's topic -> message type. namespace: e.g. ``/camera``; None picks the
    namespace that holds the most of :data:`KNOWN_TOPICS` (an error when two tie). Topics of
    an unexpected type are left out.
    """
    def matches(ns: str) -> dict[str, str]:
        out = {}
        for rel in KNOWN_TOPICS:
            full = f'{ns}/{rel}'
            want = TRANSFORM if rel == EXTRINSICS_TOPIC else (
                'sensor_msgs/msg/PointCloud2' if rel == POINTS_TOPIC else _msgtype(rel))
            if topics.get(full) == want:
                out[rel] = full
        return out

    if namespace is not None:
        ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
        found = matches(ns)
        if not found:
            raise BagError(f'expected stereofas topics under {ns or "/"} in the bag, got'
                           f' {sorted(topics)}')
        return found
    candidates = {t[:-len(rel) - 1] for t in topics for rel in KNOWN_TOPICS
                  if t.endswith('/' + rel)}
    scored = sorted(((len(matches(ns)), ns) for ns in candidates), reverse=True)
    if not scored:
        return {}
    if len(scored) > 1 and scored[1][0] == scored[0][0] and scored[0][0] > 0:
        raise BagError(f'expected one camera namespace in the bag, got {scored[0][1]} and'
                       f' {scored[1][1]} (choose one with --namespace)')
    return matches(scored[0][1])


# ------------------------------------------------------------------------- frames

def header_stamp_ns(raw: bytes | memoryview) -> int:
    """header.stamp (ns) of a serialized message that starts with a std_msgs/Header."""
    if len(raw) < 12 or raw[0] != 0 or raw[1] not in (0, 1):
        raise BagError(f'expected a CDR message starting with a header, got {bytes(raw[:12])!r}')
    order = 'little' if raw[1] == 1 else 'big'
    sec = int.from_bytes(raw[4:8], order, signed=True)
    return sec * 1_000_000_000 + int.from_bytes(raw[8:12], order)


@dataclass
class Frame:
    """One capture: its messages (relative topic -> serialized CDR) sharing ``stamp_ns``.

    index: 0-based position in the bag. log_ns: the latest bag (receive) time among them.
    """

    index: int
    stamp_ns: int
    log_ns: int
    messages: dict[str, bytes] = field(default_factory=dict)


class FrameGrouper:
    """Groups messages of the frame topics by header stamp, in stamp order.

    A frame is handed out once every expected topic has either delivered its message or
    already delivered a later stamp (each topic arrives in stamp order), or when more than
    ``max_pending`` frames wait (bounded memory). A message older than a frame already
    handed out, or a second one of a topic for the same stamp, is not grouped (``late``).
    """

    def __init__(self, expected: Collection[str], max_pending: int = MAX_PENDING_FRAMES) -> None:
        self.expected = frozenset(expected)
        self.max_pending = max_pending
        self._pending: dict[int, Frame] = {}
        self._stamps: list[int] = []  # sorted pending stamps
        self._last: dict[str, int] = {}
        self._emitted_until: int | None = None
        self._count = 0
        self.late = 0

    @property
    def pending_log_ns(self) -> int | None:
        """A lower bound of the log time of any frame still to come out (None: none)."""
        return min((f.log_ns for f in self._pending.values()), default=None)

    def push(self, rel: str, log_ns: int, raw: bytes) -> list[Frame]:
        stamp = header_stamp_ns(raw)
        if self._emitted_until is not None and stamp <= self._emitted_until:
            self.late += 1
            return []
        frame = self._pending.get(stamp)
        if frame is None:
            frame = self._pending[stamp] = Frame(-1, stamp, log_ns)
            bisect.insort(self._stamps, stamp)
        if rel in frame.messages:
            self.late += 1
            return []
        frame.messages[rel] = raw
        frame.log_ns = max(frame.log_ns, log_ns)
        self._last[rel] = max(self._last.get(rel, stamp), stamp)
        out = []
        while self._stamps:
            head = self._pending[self._stamps[0]]
            if not (len(self._stamps) > self.max_pending or self._ready(head)):
                break
            out.append(self._pop())
        return out

    def _ready(self, frame: Frame) -> bool:
        return all(rel in frame.messages or self._last.get(rel, -1) > frame.stamp_ns
                   for rel in self.expected)

    def _pop(self) -> Frame:
        stamp = self._stamps.pop(0)
        frame = self._pending.pop(stamp)
        frame.index = self._count
        self._count += 1
        self._emitted_until = stamp
        return frame

    def flush(self) -> list[Frame]:
        """The frames still waiting (at the end of the bag), in stamp order."""
        return [self._pop() for _ in range(len(self._stamps))]


# ----------------------------------------------------------------- message conversion

def decode(raw: bytes, msgtype: str) -> Any:
    return default_typestore().deserialize_cdr(raw, msgtype)


def encode(msg: Any, msgtype: str) -> bytes:
    return bytes(default_typestore().serialize_cdr(msg, msgtype))


def image_array(msg: Any, encodings: Collection[str], what: str = 'image') -> np.ndarray:
    """A view of a (rosbags) Image's pixels, as ``ros.conversions.image_to_numpy``: (H, W)
    or (H, W, C) of the encoding's dtype, channel order as encoded, row padding skipped."""
    if msg.encoding not in encodings:
        raise StereofasError(f'{what}: expected an encoding in {sorted(encodings)}, got'
                             f' {msg.encoding!r}')
    dtype, ch = _PIXEL[msg.encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    row = w * ch * np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < row or data.size != step * h:
        raise StereofasError(f'{what}: expected {w}x{h} {msg.encoding} with step >= {row} and'
                             f' step * height bytes, got step {step} and {data.size} bytes')
    rows = data.reshape(h, step)[:, :row]
    dt = np.dtype(dtype).newbyteorder('>' if msg.is_bigendian else '<')
    img = rows.view(dt).reshape((h, w) if ch == 1 else (h, w, ch))
    return img if dt.isnative else img.astype(dtype)


def image_message(arr: np.ndarray, encoding: str, header: Any) -> bytes:
    """A serialized Image of ``arr`` (host byte order, unpadded), as ``numpy_to_image``."""
    t = default_typestore().types
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    msg = t[IMAGE](header=header, height=h, width=w, encoding=encoding,
                   is_bigendian=int(_HOST_BIG), step=w * arr.dtype.itemsize * (
                       1 if arr.ndim == 2 else arr.shape[2]),
                   data=arr.reshape(-1).view(np.uint8))
    return encode(msg, IMAGE)


def camera_info_message(model: CameraModel, header: Any) -> bytes:
    """A serialized CameraInfo of a model, as ``ros.conversions.camera_info_from_model``."""
    t = default_typestore().types
    msg = t[CAMERA_INFO](
        header=header, height=model.height, width=model.width,
        distortion_model=model.distortion.model.value,
        d=np.array([float(c) for c in model.distortion.coeffs], np.float64),
        k=model.K.ravel(), r=model.R.ravel(), p=model.P.ravel(), binning_x=0, binning_y=0,
        roi=t['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0,
                                                  do_rectify=False))
    return encode(msg, CAMERA_INFO)


def with_header(msg: Any, header: Any, msgtype: str) -> bytes:
    """``msg`` re-serialized with another header (the depth node's ``info.header = ...``)."""
    return encode(replace(msg, header=header), msgtype)


def extrinsics_from_transform(msg: Any) -> Extrinsics:
    """T_rgb_from_ir from a (rosbags) TransformStamped, as ``extrinsics_from_transform``."""
    r, tr = msg.transform.rotation, msg.transform.translation
    q = np.array([r.x, r.y, r.z, r.w], dtype=np.float64)
    norm = float(np.linalg.norm(q))
    if not (math.isfinite(norm) and norm > 1e-12):
        raise CalibrationError(f'expected a finite non-zero quaternion, got {q.tolist()}')
    x, y, z, w = q / norm
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    return Extrinsics.create(rot, [tr.x, tr.y, tr.z], parent=msg.header.frame_id,
                             child=msg.child_frame_id)


# --------------------------------------------------------------------- calibration

@dataclass
class OfflineCalibration:
    """What a frame is computed with.

    use_camera_info: True (the live nodes' way) takes each frame's camera_info; ``ir`` and
    ``rgb`` then only stand in for a missing one. False: ``ir`` and ``rgb`` (from a rig
    folder) are used, scaled to the image sizes. ``files``: the calibration files used
    (name in the output calibration folder -> source path); ``notes``: fallbacks taken.
    """

    projector: Projector
    reference: np.ndarray = field(repr=False)
    T_rgb_from_ir: Extrinsics | None
    ir: CameraModel | None = None
    rgb: CameraModel | None = None
    use_camera_info: bool = True
    source: str = ''
    files: dict[str, Path] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _reference(proj: Projector, fallback_dir: Path | None, notes: list[str]) -> tuple[
        Projector, np.ndarray]:
    path = Path(proj.reference) if proj.reference else None
    if path is not None and path.is_file():
        return proj, load_reference_png(path)
    if fallback_dir is None:
        raise CalibrationError(f'expected the reference speckle image named by projector.yaml,'
                               f' got {"no file at " + str(path) if path else "none named"}')
    rig = load_projector(fallback_dir / RIG_FILES['projector'])
    if not rig.reference or not Path(rig.reference).is_file():
        raise CalibrationError(f'expected a reference image in the rig {fallback_dir}, got'
                               ' none')
    notes.append(f'the session has no reference image ({path or "none named"}): using the'
                 f' one of {fallback_dir}')
    return replace(proj, reference=rig.reference), load_reference_png(rig.reference)


def resolve_calibration(session_dir: Path | None, calibration_dir: str | os.PathLike[str] |
                        None = None, bag_extrinsics: Extrinsics | None = None
                        ) -> OfflineCalibration:
    """The calibration to process a session with (see the module docstring)."""
    notes: list[str] = []
    files: dict[str, Path] = {}
    if calibration_dir is not None:
        d = Path(calibration_dir)
        if not d.is_dir():
            raise CalibrationError(f'expected a calibration (rig) folder, got no folder at {d}')
        ir = load_camera_model(d / RIG_FILES['ir'])
        rgb = load_camera_model(d / RIG_FILES['rgb'])
        ext = load_extrinsics(d / RIG_FILES['extrinsics'])
        proj, ref = _reference(load_projector(d / RIG_FILES['projector']), None, notes)
        files.update({RIG_FILES['ir']: d / RIG_FILES['ir'], RIG_FILES['rgb']: d / RIG_FILES['rgb'],
                      RIG_FILES['extrinsics']: d / RIG_FILES['extrinsics']})
        return OfflineCalibration(proj, ref, ext, ir, rgb, False, f'the rig folder {d}', files,
                                  notes)
    rig_dir = default_rig_dir()
    cal = session_dir / CALIBRATION_DIR if session_dir is not None else None
    if cal is None or not cal.is_dir():
        notes.append(f'no session calibration folder{f" at {cal}" if cal else ""}: using the'
                     f' shipped rig {rig_dir} for what the bag does not hold')
        cal = None
    source = []

    def pick(name: str) -> Path | None:
        if cal is not None and (cal / name).is_file():
            return cal / name
        return None

    ir = rgb = None
    for key in ('ir', 'rgb'):
        p = pick(RIG_FILES[key])
        if p is not None:
            files[RIG_FILES[key]] = p
            model = load_camera_model(p)
            ir, rgb = (model, rgb) if key == 'ir' else (ir, model)
    if ir is None or rgb is None:
        ir = ir or load_camera_model(rig_dir / RIG_FILES['ir'])
        rgb = rgb or load_camera_model(rig_dir / RIG_FILES['rgb'])
    ext_path = pick(RIG_FILES['extrinsics'])
    if ext_path is not None:
        ext = load_extrinsics(ext_path)
        files[RIG_FILES['extrinsics']] = ext_path
        source.append(f'extrinsics {ext_path}')
        if bag_extrinsics is not None and not (
                np.allclose(ext.R, bag_extrinsics.R, atol=1e-9)
                and np.allclose(ext.t, bag_extrinsics.t, atol=1e-9)):
            notes.append(f"the bag's {EXTRINSICS_TOPIC} differs from {ext_path}: using the"
                         ' file (pass --calibration to choose another)')
    elif bag_extrinsics is not None:
        ext = bag_extrinsics
        source.append(f"extrinsics from the bag's {EXTRINSICS_TOPIC} topic")
    else:
        ext = load_extrinsics(rig_dir / RIG_FILES['extrinsics'])
        files[RIG_FILES['extrinsics']] = rig_dir / RIG_FILES['extrinsics']
        notes.append(f'no extrinsics in the session or the bag: using {rig_dir}')
        source.append(f'extrinsics {rig_dir / RIG_FILES["extrinsics"]}')
    proj_path = pick(RIG_FILES['projector']) or rig_dir / RIG_FILES['projector']
    if cal is not None and proj_path.parent != cal:
        notes.append(f'no projector.yaml in {cal}: using {proj_path}')
    proj, ref = _reference(load_projector(proj_path), rig_dir, notes)
    source.append(f'projector {proj_path}, reference {proj.reference}')
    return OfflineCalibration(proj, ref, ext, ir, rgb, True,
                              'camera_info of each frame; ' + '; '.join(source), files, notes)


def write_calibration(cal: OfflineCalibration, dest: Path) -> list[Path]:
    """The calibration used, self-contained, in ``dest/calibration/`` (0700, files 0600):
    camera YAMLs, extrinsics.yaml, projector.yaml naming the reference PNG beside it."""
    with tempfile.TemporaryDirectory(prefix='stereofas_cal_') as tmp:
        t = Path(tmp)
        srcs = [p for name, p in cal.files.items() if name in (RIG_FILES['ir'], RIG_FILES['rgb'])]
        if cal.T_rgb_from_ir is not None:
            srcs.append(save_extrinsics(t / RIG_FILES['extrinsics'], cal.T_rgb_from_ir))
        ref = Path(cal.projector.reference)
        srcs.append(save_projector(t / RIG_FILES['projector'],
                                   replace(cal.projector, reference=ref.name)))
        srcs.append(ref)
        return copy_calibration(srcs, dest)


# ------------------------------------------------------------------------- sessions

@dataclass
class SessionInfo:
    """What is known about the session a bag belongs to."""

    folder: Path | None
    metadata: SessionMetadata | None
    extra: dict[str, Any]
    custom_data: dict[str, str]
    notes: list[str] = field(default_factory=list)


def session_of(bag: BagPlayback) -> SessionInfo:
    """The session folder (holding session.yaml or calibration/ beside the bag folder) and
    the metadata: the bag's custom data ``stereofas.session``, else its session.yaml."""
    layout = bag.layout
    folder = layout.folder if layout.folder is not None else layout.path.parent
    candidates = [folder.parent] + ([folder] if layout.folder is None else [])
    session_dir = next((c for c in candidates if (c / SESSION_YAML).is_file()
                        or (c / CALIBRATION_DIR).is_dir()), None)
    notes: list[str] = []
    meta = None
    extra: dict[str, Any] = {}
    custom = bag.custom_data
    if custom.get(SESSION_KEY):
        try:
            meta = SessionMetadata.from_yaml(custom[SESSION_KEY])
        except SessionError as exc:
            notes.append(f'custom data {SESSION_KEY} of {bag.path}: {exc}')
    if session_dir is not None and (session_dir / SESSION_YAML).is_file():
        try:
            file_meta, extra = read_session_yaml(session_dir)
            meta = meta or file_meta
        except SessionError as exc:
            notes.append(str(exc))
    return SessionInfo(session_dir, meta, extra, custom, notes)


def read_extrinsics_topic(bag: BagPlayback, topics: Mapping[str, str]) -> Extrinsics | None:
    """The first message of the bag's extrinsics topic (None: no such topic)."""
    name = topics.get(EXTRINSICS_TOPIC)
    if name is None:
        return None
    for _, _, raw in bag.messages([name]):
        try:
            return extrinsics_from_transform(decode(raw, TRANSFORM))
        except StereofasError as exc:
            raise CalibrationError(f'{bag.path}: {name}: {exc}') from None
        except Exception as exc:  # noqa: BLE001 - undecodable CDR
            raise BagError(f'{bag.path}: {name}: expected a TransformStamped, got:'
                           f' {type(exc).__name__}: {exc}') from None
    return None


# ------------------------------------------------------------------- per frame work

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


def _png(img: np.ndarray, color: bool = False) -> bytes:
    if color:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
    ok, buf = cv2.imencode('.png', img)
    if not ok:
        raise StereofasError(f'expected to encode a PNG of {img.dtype} {img.shape}, got a'
                             ' failure')
    return buf.tobytes()


class FrameProcessor:
    """Depth and D2C of frames, the live nodes' way; one per process (builds the matcher
    and the aligner once and again only when the calibration of a frame changes)."""

    def __init__(self, calibration: OfflineCalibration, recompute: bool = True,
                 raw_exports: bool = False) -> None:
        self.cal = calibration
        self.recompute = recompute
        self.raw_exports = raw_exports
        self.config = MatcherConfig()
        self.options = D2COptions()
        self._matcher: SpeckleDepth | None = None
        self._aligner: DepthToColor | None = None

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
            fx = model.intrinsics.fx
            if self._matcher is None or self._matcher.fx != fx:
                self._matcher = SpeckleDepth(fx, self.cal.projector, self.cal.reference,
                                             self.config)
            ref = self.cal.reference
            if img.shape != ref.shape:
                raise StereofasError(
                    f'expected speckle frames of the reference size {ref.shape[1]}x'
                    f'{ref.shape[0]}, got {img.shape[1]}x{img.shape[0]}')
            depth = self._matcher.compute(img).depth_mm
            if (model.width, model.height) != (depth.shape[1], depth.shape[0]):
                raise StereofasError(f'expected camera_info of the image size, got'
                                     f' {model.width}x{model.height}')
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
            rgbi = image_array(msgs['aligned/rgbi/image_raw'], ('8UC4', 'rgba8'),
                               'aligned/rgbi/image_raw')
            res.arrays['rgbi'] = rgbi
            res.arrays.setdefault('aligned_ir', rgbi[..., 3])
        elif 'rgb' in res.arrays and 'aligned_ir' in res.arrays:
            ir = res.arrays['aligned_ir']
            res.arrays['rgbi'] = make_rgbi(res.arrays['rgb'], ir,
                                           8 if ir.dtype == np.uint8 else IR_BITS)
        res.aligned_source = 'recorded'
        return True

    def _align(self, msgs: Mapping[str, Any], depth: tuple, res: FrameResult
               ) -> tuple[Any, str, CameraModel]:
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
        if self._aligner is None or not self._aligner.matches(ir_model, rgb_model, ext,
                                                              self.options):
            self._aligner = DepthToColor(ir_model, rgb_model, ext, self.options)
        out = align_frame(self._aligner, depth_mm, res.arrays['ir'], rgb_img, IR_BITS)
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
                msgs[rel] = decode(raw, _msgtype(rel))
            except Exception as exc:  # noqa: BLE001 - an undecodable message: skip it
                res.problems.append(f'{rel}: expected a {_msgtype(rel)}, got an undecodable'
                                    f' message ({type(exc).__name__}: {exc})')
        try:
            if 'rgb/image_raw' in msgs:
                rgb = image_array(msgs['rgb/image_raw'], RGB_ENCODINGS, 'rgb/image_raw')
                if msgs['rgb/image_raw'].encoding == 'bgr8':
                    rgb = cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB)
                res.arrays['rgb'] = rgb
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
                res.messages['depth/image_raw'] = image_message(depth[3], '16UC1', header)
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
                                                                    '16UC1', header)
            res.messages['aligned/ir/image_raw'] = image_message(a['aligned_ir'], ir_encoding,
                                                                 header)
            res.messages['aligned/rgbi/image_raw'] = image_message(a['rgbi'], '8UC4', header)
            res.messages['aligned/camera_info'] = camera_info_message(rgb_model, header)
        if mode == 'export':
            res.png = self._pngs(res.arrays)
        if mode != 'arrays':
            res.arrays = {}
        return res

    def _pngs(self, a: Mapping[str, np.ndarray]) -> dict[str, bytes]:
        out = {}
        if 'rgb' in a:
            out['rgb'] = _png(a['rgb'], color=True)
        if 'aligned_ir' in a:
            out['ir'] = _png(a['aligned_ir'])
        if 'aligned_depth' in a:
            out['depth'] = _png(a['aligned_depth'])
        if 'rgbi' in a:
            out['rgbi'] = _png(a['rgbi'], color=True)
        if self.raw_exports:
            for name, key in (('ir_raw', 'ir'), ('speckle_raw', 'speckle'), ('depth_raw',
                                                                            'depth')):
                if key in a:
                    out[name] = _png(a[key])
        return out


# ---------------------------------------------------------------------- worker pool

_WORKER: FrameProcessor | None = None
_WORKER_SLOTS: list[SharedMemory] = []


def _init_worker(calibration: OfflineCalibration, recompute: bool, raw_exports: bool,
                 slot_names: Sequence[str] = ()) -> None:
    global _WORKER, _WORKER_SLOTS
    cv2.setNumThreads(1)  # one process per core already
    _WORKER = FrameProcessor(calibration, recompute, raw_exports)
    _WORKER_SLOTS = [SharedMemory(name=n) for n in slot_names]


def _work(frame: Frame, mode: str) -> FrameResult:
    assert _WORKER is not None
    return _WORKER.run(frame, mode)


_SlotIndex = list[tuple[str, int, int]]


def _pack(buf: memoryview, start: int, items: Mapping[str, bytes]
          ) -> tuple[_SlotIndex, int] | None:
    """Copy ``items`` into ``buf`` from ``start``: (key, offset, length) per item and the end,
    or None if they do not fit."""
    index, pos = [], start
    for key, data in items.items():
        n = len(data)
        if pos + n > len(buf):
            return None
        buf[pos:pos + n] = data
        index.append((key, pos, n))
        pos += n
    return index, pos


def _unpack(buf: memoryview, index: _SlotIndex) -> dict[str, bytes]:
    return {key: bytes(buf[pos:pos + n]) for key, pos, n in index}


_OUT_FIELD = {'bag': 'messages', 'export': 'png'}  # the bulky part of a result, per mode


def _work_in_slot(slot: int, index: _SlotIndex, meta: tuple[int, int, int], mode: str
                  ) -> tuple[FrameResult, _SlotIndex | None]:
    """:func:`_work` on a frame whose messages are in shared-memory slot ``slot``; the
    result's messages (or PNGs) go back through the same slot when they fit after the
    input, else through the pipe with the rest of the result."""
    buf = _WORKER_SLOTS[slot].buf
    res = _work(Frame(*meta, messages=_unpack(buf, index)), mode)
    name = _OUT_FIELD.get(mode)
    if name is None:
        return res, None
    start = max((pos + n for _, pos, n in index), default=0)
    packed = _pack(buf, start, getattr(res, name))
    if packed is None:
        return res, None
    setattr(res, name, {})
    return res, packed[0]


class _Slots:
    """Shared-memory buffers that carry a frame's messages to a worker and its results back:
    through the pool's pipes, megabytes cost milliseconds of CPU on both sides."""

    def __init__(self, count: int, size: int | None = None) -> None:
        self.blocks: list[SharedMemory] = []
        try:
            for _ in range(count):
                self.blocks.append(SharedMemory(create=True, size=size or SLOT_BYTES))
        except BaseException:
            self.close()
            raise
        self.free = list(range(count))

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.blocks]

    def put(self, frame: Frame) -> tuple[int, _SlotIndex] | None:
        """A free slot holding the frame's messages, or None (no slot free, too large)."""
        if not self.free:
            return None
        slot = self.free[-1]
        packed = _pack(self.blocks[slot].buf, 0, frame.messages)
        if packed is None:
            return None
        self.free.pop()
        return slot, packed[0]

    def take(self, slot: int, res: FrameResult, index: _SlotIndex | None, mode: str
             ) -> FrameResult:
        """The full result of a frame sent in ``slot``; the slot is free again."""
        if index is not None:
            setattr(res, _OUT_FIELD[mode], _unpack(self.blocks[slot].buf, index))
        self.release(slot)
        return res

    def release(self, slot: int) -> None:
        self.free.append(slot)

    def close(self) -> None:
        for b in self.blocks:
            b.close()
            b.unlink()
        self.blocks = []


def _mp_context() -> Any:
    """forkserver (else spawn): never a plain fork, which copies OpenCV's worker-thread pool
    of a parent that already ran OpenCV code in a state that deadlocks the child. The fork
    server imports this module once; workers fork from it quickly."""
    if 'forkserver' in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context('forkserver')
        ctx.set_forkserver_preload([__name__])
        return ctx
    return multiprocessing.get_context('spawn')


def warm_up_workers(jobs: int) -> None:
    """Start the fork server now (it imports this module in the background) so that the
    workers of a :class:`FramePool` created a little later start at once."""
    if jobs > 1 and 'forkserver' in multiprocessing.get_all_start_methods():
        from multiprocessing import forkserver

        _mp_context()
        forkserver.ensure_running()


class FramePool:
    """Runs :meth:`FrameProcessor.run` on ``jobs`` worker processes (1: in this process),
    results in submission order, at most ``in_flight`` frames outstanding. Frames and results
    travel through shared memory (:class:`_Slots`) where they fit."""

    def __init__(self, calibration: OfflineCalibration, mode: str, jobs: int = 2,
                 recompute: bool = True, raw_exports: bool = False,
                 in_flight: int | None = None) -> None:
        if not isinstance(jobs, int) or jobs < 1:
            raise StereofasError(f'expected --jobs >= 1, got {jobs!r}')
        self.mode = mode
        self.jobs = jobs
        self.in_flight = in_flight or 2 * jobs + 1
        self._queue: deque[tuple[Future | FrameResult, int | None]] = deque()
        self._frames: deque[Frame] = deque()
        self._local: FrameProcessor | None = None
        self._pool: ProcessPoolExecutor | None = None
        self._slots: _Slots | None = None
        if jobs == 1:
            self._local = FrameProcessor(calibration, recompute, raw_exports)
        else:
            self._slots = _Slots(self.in_flight)
            try:
                self._pool = ProcessPoolExecutor(
                    jobs, mp_context=_mp_context(), initializer=_init_worker,
                    initargs=(calibration, recompute, raw_exports, self._slots.names))
            except BaseException:
                self._slots.close()
                raise

    @property
    def pending(self) -> list[Frame]:
        """Frames submitted whose results were not taken yet."""
        return list(self._frames)

    def submit(self, frame: Frame) -> list[FrameResult]:
        """Queue a frame; returns the results that are ready (in order), waiting for the
        oldest while ``in_flight`` frames are outstanding."""
        self._frames.append(frame)
        if self._local is not None:
            self._queue.append((self._local.run(frame, self.mode), None))
        else:
            assert self._pool is not None and self._slots is not None
            put = self._slots.put(frame)
            if put is None:  # through the pipe
                self._queue.append((self._pool.submit(_work, frame, self.mode), None))
            else:
                slot, index = put
                meta = (frame.index, frame.stamp_ns, frame.log_ns)
                try:
                    fut = self._pool.submit(_work_in_slot, slot, index, meta, self.mode)
                except BaseException:
                    self._slots.release(slot)
                    raise
                self._queue.append((fut, slot))
        return self._take(block_while_full=True)

    def _take(self, block_while_full: bool = False, all_: bool = False) -> list[FrameResult]:
        out = []
        while self._queue:
            head, slot = self._queue[0]
            full = block_while_full and len(self._queue) >= self.in_flight
            if isinstance(head, Future) and not (head.done() or full or all_):
                break
            self._queue.popleft()
            self._frames.popleft()
            if not isinstance(head, Future):
                out.append(head)
            elif slot is None:
                out.append(head.result())
            else:
                assert self._slots is not None
                try:
                    res, index = head.result()
                except BaseException:
                    self._slots.release(slot)
                    raise
                out.append(self._slots.take(slot, res, index, self.mode))
        return out

    def drain(self) -> list[FrameResult]:
        """Every outstanding result, in order."""
        return self._take(all_=True)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._slots is not None:
            self._slots.close()
            self._slots = None

    def __enter__(self) -> FramePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -------------------------------------------------------------------------- reading

@dataclass
class OpenedBag:
    """A bag opened for offline work: its camera topics and session."""

    bag: BagPlayback
    topics: dict[str, str]  # relative -> the bag's topic
    session: SessionInfo

    @property
    def path(self) -> Path:
        return self.bag.path

    def frame_topics(self, include_derived: bool) -> list[str]:
        """The relative frame topics that have messages."""
        rels = RAW_TOPICS + (DEPTH_TOPICS + ALIGNED_TOPICS if include_derived else ())
        return [r for r in rels if r in self.topics and self.bag.topics[self.topics[r]].count]

    def expected_frames(self) -> int:
        counts = [self.bag.topics[self.topics[r]].count for r in FRAME_TOPICS
                  if r in self.topics and r.endswith('image_raw')]
        return max(counts, default=0)

    def close(self) -> None:
        self.bag.close()


def open_bag(path: str | os.PathLike[str], namespace: str | None = None) -> OpenedBag:
    """Open a recorded session's bag (:class:`BagError` naming the file and the problem)."""
    bag = BagPlayback(path)
    try:
        topics = camera_topics({t: i.msgtype for t, i in bag.topics.items()}, namespace)
        if not any(r in topics for r in FRAME_TOPICS if r.endswith('image_raw')):
            raise BagError(f'{bag.path}: expected stereofas image topics (rgb/, ir/, speckle/,'
                           f' depth/ image_raw), got {sorted(bag.topics) or "no topics"}')
        return OpenedBag(bag, topics, session_of(bag))
    except BaseException:
        bag.close()
        raise


def iter_frames(opened: OpenedBag, include_derived: bool = True) -> Iterator[Frame]:
    """The bag's frames in stamp order (messages of the frame topics only)."""
    rels = opened.frame_topics(include_derived)
    by_name = {opened.topics[r]: r for r in rels}
    grouper = FrameGrouper(rels)
    for name, log_ns, raw in opened.bag.messages(list(by_name)):
        yield from _push(grouper, by_name[name], log_ns, raw, opened.path)
    yield from grouper.flush()


def _push(grouper: FrameGrouper, rel: str, log_ns: int, raw: bytes, path: Path) -> list[Frame]:
    try:
        return grouper.push(rel, log_ns, raw)
    except BagError as exc:
        raise BagError(f'{path}: {rel}: {exc}') from None


# --------------------------------------------------------------------------- process

@dataclass
class Report:
    """What an offline run did. duration_s: the session's length (frames x frame period);
    wall_s: the time it took."""

    frames: int = 0
    depth_frames: int = 0
    aligned_frames: int = 0
    problems: list[str] = field(default_factory=list)
    problem_frames: int = 0
    notes: list[str] = field(default_factory=list)
    calibration: str = ''
    duration_s: float = 0.0
    wall_s: float = 0.0
    outputs: list[Path] = field(default_factory=list)
    first_stamp: int | None = None
    last_stamp: int | None = None

    def add(self, res: FrameResult) -> None:
        self.frames += 1
        self.depth_frames += bool(res.depth_source)
        self.aligned_frames += bool(res.aligned_source)
        if res.problems:
            self.problem_frames += 1
            if len(self.problems) < 5:
                self.problems += [f'frame {res.index} (stamp {res.stamp_ns}): {p}'
                                  for p in res.problems]
        if self.first_stamp is None:
            self.first_stamp = res.stamp_ns
        self.last_stamp = res.stamp_ns if self.last_stamp is None else max(self.last_stamp,
                                                                           res.stamp_ns)

    def finish(self, t0: float) -> None:
        self.wall_s = time.perf_counter() - t0
        if self.frames > 1 and self.first_stamp is not None and self.last_stamp is not None:
            span = (self.last_stamp - self.first_stamp) / 1e9
            self.duration_s = span * self.frames / (self.frames - 1)

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else 0.0


Progress = Callable[[int, int], None]


def _check_new_output(out_bag: Path, with_session: bool) -> None:
    if out_bag.exists() or out_bag.is_symlink():
        raise BagError(f'expected a new output bag path, got existing {out_bag} (never'
                       ' overwritten)')
    parent = out_bag.parent
    for p in (parent / SESSION_YAML, parent / CALIBRATION_DIR):
        if p.exists() and (with_session or p.name == CALIBRATION_DIR):
                raise SessionError(
                    f'expected no {p.name} in {parent} (the session files go beside the new'
                    f' bag), got an existing {p}; give OUT_BAG as NEW_FOLDER/bag')


def _mkdir_private(path: Path) -> Path | None:
    """Create ``path`` and missing parents with mode 0700; returns the topmost folder
    created (None: it existed)."""
    missing = [p for p in (path, *path.parents) if not p.exists()]
    for p in reversed(missing):
        os.mkdir(p, DIR_MODE)
        os.chmod(p, DIR_MODE)
    return missing[-1] if missing else None


def process_bag(in_bag: str | os.PathLike[str], out_bag: str | os.PathLike[str], *,
                calibration_dir: str | os.PathLike[str] | None = None, jobs: int = 2,
                namespace: str | None = None, progress: Progress | None = None) -> Report:
    """Depth and D2C for every frame of ``in_bag`` into the new bag ``out_bag``.

    Raw topics are copied as they are (same bytes, times, QoS, definitions); depth/* (when
    the bag has speckle images) and aligned/* are replaced by the computed ones, with the
    input stamps and the nodes' names, types, encodings and frames (aligned/points is left
    out). Computed messages get the bag time of their frame's last input message, so the
    file stays in time order. The session metadata
    goes into the custom data and a session.yaml beside ``out_bag``, the calibration used
    into ``calibration/`` beside it. ``out_bag`` is never overwritten; a failed run removes
    what it wrote.
    """
    t0 = time.perf_counter()
    out = Path(out_bag)
    opened = open_bag(in_bag, namespace)
    warm_up_workers(jobs)
    created: list[Path] = []
    try:
        session = opened.session
        _check_new_output(out, session.metadata is not None)
        bag_ext = read_extrinsics_topic(opened.bag, opened.topics)
        cal = resolve_calibration(session.folder, calibration_dir, bag_ext)
        report = Report(notes=session.notes + cal.notes, calibration=cal.source)
        recompute_depth = 'speckle/image_raw' in opened.topics
        if POINTS_TOPIC in opened.topics:
            report.notes.append(f'{POINTS_TOPIC} is not copied (it would hold the old'
                                ' alignment) nor recomputed: the aligned depth and RGB give it')
        derived = set(ALIGNED_TOPICS) | {POINTS_TOPIC}
        if recompute_depth:
            derived |= set(DEPTH_TOPICS)
        rel_of = {v: k for k, v in opened.topics.items()}
        frame_rels = [r for r in opened.frame_topics(include_derived=not recompute_depth)
                      if r not in ALIGNED_TOPICS]
        top = _mkdir_private(out.parent)
        if top is not None:
            created.append(top)
        writer = BagWriter(out, background=False)
        created.append(out)
        conns = _connections(opened)
        with writer, FramePool(cal, 'bag', jobs) as pool:
            for key, value in session.custom_data.items():
                writer.set_custom_data(key, value)
            for name, conn in conns.items():
                if rel_of.get(name) in derived:
                    continue
                msgdef = getattr(conn.msgdef, 'data', '') or None
                writer.add_topic(name, conn.msgtype, list(conn.ext.offered_qos_profiles),
                                 msgdef=msgdef, rihs01=(conn.digest or None) if msgdef
                                 else None)
            ns = _namespace(opened.topics)
            for rel in (*DEPTH_TOPICS, *ALIGNED_TOPICS) if recompute_depth else ALIGNED_TOPICS:
                writer.add_topic(f'{ns}/{rel}', _msgtype(rel), [make_qos('reliable')])
            _run_process(opened, writer, pool, frame_rels, derived, report, progress, ns)
        report.outputs.append(out)
        created.append(out.parent / CALIBRATION_DIR)
        cal_files = write_calibration(cal, out.parent)
        if session.metadata is not None:
            extra = _out_extra(session, out, writer, cal, report, in_bag, cal_files)
            created.append(out.parent / SESSION_YAML)
            report.outputs.append(write_session_yaml(out.parent, session.metadata, extra))
        else:
            report.notes.append('the bag has no session metadata: no session.yaml written')
        report.finish(t0)
        return report
    except BaseException:
        for p in reversed(created):  # only what this run created
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            elif p.exists():
                p.unlink()
        raise
    finally:
        opened.close()


def _namespace(topics: Mapping[str, str]) -> str:
    rel, full = next(iter(topics.items()))
    return full[:-len(rel) - 1]


def _connections(opened: OpenedBag) -> dict[str, Any]:
    """topic -> the input's rosbags Connection (definition, hash, QoS), first one per topic."""
    from rosbags.rosbag2 import Reader

    try:
        with Reader(opened.path) as reader:
            out: dict[str, Any] = {}
            for c in reader.connections:
                out.setdefault(c.topic, c)
            return out
    except Exception as exc:  # noqa: BLE001 - reader errors of a damaged file
        raise BagError(f'expected a readable rosbag2 at {opened.path}, got: {exc}') from None


def _run_process(opened: OpenedBag, writer: BagWriter, pool: FramePool, frame_rels: list[str],
                 derived: set[str], report: Report, progress: Progress | None,
                 ns: str) -> None:
    """Copy raw messages and write computed ones, in (nearly) time order: a raw message is
    written once no frame that may still produce an earlier output is outstanding."""
    rel_of = {v: k for k, v in opened.topics.items()}
    grouper = FrameGrouper(frame_rels)
    raw_queue: deque[tuple[str, int, bytes]] = deque()
    last_out = 0
    total = opened.expected_frames()

    def write_raw(until: int | None) -> None:
        while raw_queue and (until is None or raw_queue[0][1] <= until):
            writer.write(*raw_queue.popleft())

    def write_results(results: list[FrameResult]) -> None:
        nonlocal last_out
        for res in results:
            log = max(res.log_ns, last_out)
            write_raw(log)
            for rel, data in res.messages.items():
                writer.write(f'{ns}/{rel}', log, data)
            last_out = log
            report.add(res)
            if progress is not None:
                progress(report.frames, max(total, report.frames))

    def horizon() -> int | None:
        bounds = [f.log_ns for f in pool.pending]
        g = grouper.pending_log_ns
        if g is not None:
            bounds.append(g)
        return min(bounds) if bounds else None

    for name, log_ns, raw in opened.bag.messages():
        rel = rel_of.get(name)
        if rel in derived:
            continue
        raw_queue.append((name, log_ns, raw))
        if rel in grouper.expected:
            for frame in _push(grouper, rel, log_ns, raw, opened.path):
                write_results(pool.submit(frame))
        write_raw(horizon())
    for frame in grouper.flush():
        write_results(pool.submit(frame))
    write_results(pool.drain())
    write_raw(None)
    if grouper.late:
        report.notes.append(f'{grouper.late} message(s) not grouped into frames (a stamp seen'
                            ' twice or out of order); copied as they are')


def _out_extra(session: SessionInfo, out: Path, writer: BagWriter, cal: OfflineCalibration,
               report: Report, in_bag: Any, cal_files: list[Path]) -> dict[str, Any]:
    stats = writer.stats
    old_topics = session.extra.get('topics') if isinstance(session.extra.get('topics'),
                                                           dict) else {}
    topics = {}
    for t, s in stats.items():
        rec = {'type': s.msgtype, 'count': s.count, 'first_ns': s.first_ns,
               'last_ns': s.last_ns}
        old = old_topics.get(t)
        if isinstance(old, dict) and 'dropped' in old and old.get('count') == s.count:
            rec['dropped'] = old['dropped']
        topics[t] = rec
    extra = {k: v for k, v in session.extra.items()
             if k not in ('bag', 'topics', 'calibration', 'processed')}
    extra.update({
        'bag': out.name,
        'topics': topics,
        'calibration': [str(p.relative_to(out.parent)) for p in cal_files],
        'processed': {
            'tool': 'stereofas process',
            'time': datetime.now(timezone.utc),
            'source_bag': str(Path(in_bag).resolve()),
            'calibration_source': cal.source,
            'frames': report.frames,
            'depth_frames': report.depth_frames,
            'aligned_frames': report.aligned_frames,
        },
    })
    return extra


# ---------------------------------------------------------------------------- export

INDEX_COLUMNS = ('frame', 'stamp_ns', 'subject_id', 'attack_type', 'pai_id', 'rgb', 'ir',
                 'depth', 'rgbi', 'aligned')


def _write_private(path: Path, data: bytes, overwrite: bool) -> None:
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    fd = os.open(path, flags, FILE_MODE)
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, 'wb') as f:
            fd = -1
            f.write(data)
    finally:
        if fd >= 0:
            os.close(fd)


def frame_file_name(index: int, stamp_ns: int) -> str:
    """``000012_1765516812400000000.png``: frame index (sorts), then the capture stamp."""
    return f'{index:06d}_{stamp_ns}.png'


def export_bag(bag_path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *,
               force: bool = False, calibration_dir: str | os.PathLike[str] | None = None,
               recompute: bool = False, raw: bool = False, jobs: int = 2,
               namespace: str | None = None, progress: Progress | None = None) -> Report:
    """A data-set folder from a session bag (see ``stereofas export --help``).

    Per frame: ``rgb/`` (8-bit RGB), ``ir/`` (the 960 nm IR registered to the RGB camera,
    8 or 16 bit as recorded), ``depth/`` (16-bit mm registered to the RGB camera, 0 =
    invalid), ``rgbi/`` (8-bit R, G, B + IR960 in alpha); ``raw`` adds ``ir_raw/``,
    ``speckle_raw/``, ``depth_raw/`` in the IR camera's frame. The bag's aligned topics are
    used where recorded (unless ``recompute`` or ``calibration_dir``), else computed.
    ``index.csv`` lists the frames; ``session.yaml`` and ``calibration/`` come along.
    Folders are 0700, files 0600 (biometric data).
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise StereofasError(f'expected an output folder, got a file at {out}')
    if out.is_dir() and any(out.iterdir()) and not force:
        raise StereofasError(f'expected an empty or new output folder, got {out} with files'
                             ' in it (--force writes into it, replacing files of the same'
                             ' names)')
    opened = open_bag(bag_path, namespace)
    warm_up_workers(jobs)
    try:
        session = opened.session
        recompute = recompute or calibration_dir is not None
        bag_ext = read_extrinsics_topic(opened.bag, opened.topics)
        cal = resolve_calibration(session.folder, calibration_dir, bag_ext)
        report = Report(notes=session.notes + cal.notes, calibration=cal.source)
        names = EXPORT_IMAGES + (EXPORT_RAW_IMAGES if raw else ())
        for folder in (out, *(out / n for n in names)):
            _mkdir_private(folder)
            os.chmod(folder, DIR_MODE)
        meta = session.metadata
        ident = {'subject_id': meta.subject_id if meta else '',
                 'attack_type': meta.attack_type.value if meta else '',
                 'pai_id': meta.pai_id if meta else ''}
        rows = []
        total = opened.expected_frames()

        def take(results: list[FrameResult]) -> None:
            for res in results:
                fname = frame_file_name(res.index, res.stamp_ns)
                paths = {}
                for name, data in res.png.items():
                    _write_private(out / name / fname, data, force)
                    paths[name] = f'{name}/{fname}'
                rows.append({'frame': res.index, 'stamp_ns': res.stamp_ns, **ident,
                             **{k: paths.get(k, '') for k in EXPORT_IMAGES},
                             'aligned': res.aligned_source or 'none',
                             **{k: paths.get(k, '') for k in names[len(EXPORT_IMAGES):]}})
                report.add(res)
                if progress is not None:
                    progress(report.frames, max(total, report.frames))

        with FramePool(cal, 'export', jobs, recompute=recompute, raw_exports=raw) as pool:
            for frame in iter_frames(opened, include_derived=True):
                take(pool.submit(frame))
            take(pool.drain())
        columns = list(INDEX_COLUMNS) + list(names[len(EXPORT_IMAGES):])
        text = _csv_text(columns, rows)
        _write_private(out / 'index.csv', text.encode('utf-8'), force)
        report.outputs.append(out / 'index.csv')
        cal_out = out / CALIBRATION_DIR
        if cal_out.is_dir() and force:
            shutil.rmtree(cal_out)
        write_calibration(cal, out)
        if meta is not None:
            extra = dict(session.extra)
            extra['export'] = {'tool': 'stereofas export', 'time': datetime.now(timezone.utc),
                               'source_bag': str(Path(bag_path).resolve()),
                               'frames': report.frames,
                               'aligned': 'computed' if recompute else
                               'recorded where the bag has it, else computed',
                               'calibration_source': cal.source}
            report.outputs.append(write_session_yaml(out, meta, extra))
        else:
            report.notes.append('the bag has no session metadata: no session.yaml written')
        report.finish(t0)
        return report
    finally:
        opened.close()


def _csv_text(columns: list[str], rows: Iterable[dict[str, Any]]) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, lineterminator='\n')
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


# --------------------------------------------------------------------------- preview

LABEL_H = 32  # px, the label strip above each preview panel
PANELS = ('RGB', 'IR (before alignment)', 'depth (before alignment)', 'IR (aligned to RGB)',
          'depth (aligned to RGB)', 'depth edges over RGB')


def depth_range_mm(*depths: np.ndarray) -> tuple[int, int]:
    """A robust colour range (0.2 / 99.8 percentiles of the valid depth, mm)."""
    vals = np.concatenate([d[d > 0].ravel() for d in depths if d is not None] or [np.zeros(0)])
    if vals.size == 0:
        return 0, 1
    lo, hi = (int(v) for v in np.percentile(vals, [0.2, 99.8]))
    return lo, max(hi, lo + 1)


def colorize_depth(depth_mm: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """(H, W) uint16 mm -> (H, W, 3) uint8 RGB (turbo, near = red), invalid black."""
    x = (depth_mm.astype(np.float32) - lo) * (255.0 / (hi - lo))
    x = 255.0 - np.clip(x, 0, 255)
    bgr = cv2.applyColorMap(x.astype(np.uint8), cv2.COLORMAP_TURBO)
    bgr[depth_mm == 0] = 0
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def depth_edges(depth_mm: np.ndarray, min_jump_mm: float = 15.0, rel_jump: float = 0.03
                ) -> np.ndarray:
    """(H, W) bool: the near side of depth discontinuities (object outlines).

    Holes (no depth: projector shadows, out of range) first take the farthest depth within
    15 px, so an outline next to a shadow counts; a valid pixel is an edge where a 3x3
    neighbour is farther by more than ``max(min_jump_mm, rel_jump * depth)``.
    """
    valid = depth_mm > 0
    d = depth_mm.astype(np.float32)
    filled = d.copy()
    holes = ~valid
    filled[holes] = cv2.dilate(d, np.ones((31, 31), np.uint8))[holes]  # the far side
    holes = filled == 0
    k5 = np.ones((5, 5), np.uint8)
    for _ in range(64):
        if not holes.any():
            break
        grown = cv2.dilate(filled, k5)
        filled[holes] = grown[holes]
        holes = filled == 0
    far = cv2.dilate(filled, np.ones((3, 3), np.uint8))
    return valid & (far - d > np.maximum(min_jump_mm, rel_jump * d))


def _to_rgb8(img: np.ndarray) -> np.ndarray:
    if img.ndim == 3:
        return img[..., :3]
    if img.dtype == np.uint16:
        img = np.minimum(img >> (IR_BITS - 8), 255).astype(np.uint8) if img.max() < 1024 \
            else (img >> 8).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)


def _panel(img: np.ndarray, label: str, size: tuple[int, int],
           legend: tuple[int, int] | None = None) -> np.ndarray:
    """One labelled panel: (size[1] + LABEL_H, size[0], 3) uint8, the image centred."""
    w, h = size
    out = np.zeros((h + LABEL_H, w, 3), np.uint8)
    out[:LABEL_H] = (40, 40, 40)
    img = _to_rgb8(img)
    ih, iw = img.shape[:2]
    s = min(w / iw, h / ih)
    if s != 1.0:
        img = cv2.resize(img, (max(1, round(iw * s)), max(1, round(ih * s))),
                         interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_NEAREST)
        ih, iw = img.shape[:2]
    y0, x0 = LABEL_H + (h - ih) // 2, (w - iw) // 2
    out[y0:y0 + ih, x0:x0 + iw] = img
    cv2.putText(out, label, (8, LABEL_H - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                (255, 255, 255), 1, cv2.LINE_AA)
    if legend is not None:
        lo, hi = legend
        bar_h, bar_w = int(h * 0.6), 16
        bx, by = w - bar_w - 64, LABEL_H + (h - bar_h) // 2
        ramp = np.linspace(lo, hi, bar_h).astype(np.float32)[:, None].repeat(bar_w, 1)
        out[by:by + bar_h, bx:bx + bar_w] = colorize_depth(
            np.maximum(ramp, 1).astype(np.uint16), lo, hi)
        for text, y in ((f'{lo} mm', by + 10), (f'{hi} mm', by + bar_h)):
            cv2.putText(out, text, (bx + bar_w + 4, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (255, 255, 255), 1, cv2.LINE_AA)
    return out


def preview_image(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """Figure 6 of the paper as one (2 (Hc + LABEL_H), 3 Wc, 3) uint8 RGB image: RGB, IR and
    depth before alignment; IR and depth after it; depth edges over the RGB image."""
    need = ('rgb', 'ir', 'depth', 'aligned_ir', 'aligned_depth')
    missing = [k for k in need if k not in arrays]
    if missing:
        raise StereofasError(f'expected rgb, ir, depth and aligned images for the preview,'
                             f' got none for {", ".join(missing)}')
    rgb = arrays['rgb']
    size = (rgb.shape[1], rgb.shape[0])
    lo, hi = depth_range_mm(arrays['depth'], arrays['aligned_depth'])
    edges = depth_edges(arrays['aligned_depth'])
    overlay = rgb.copy()
    overlay[cv2.dilate(edges.astype(np.uint8), np.ones((2, 2), np.uint8)) > 0] = (0, 255, 0)
    panels = [
        _panel(rgb, PANELS[0], size),
        _panel(arrays['ir'], PANELS[1], size),
        _panel(colorize_depth(arrays['depth'], lo, hi), PANELS[2], size, (lo, hi)),
        _panel(arrays['aligned_ir'], PANELS[3], size),
        _panel(colorize_depth(arrays['aligned_depth'], lo, hi), PANELS[4], size, (lo, hi)),
        _panel(overlay, PANELS[5], size),
    ]
    return np.vstack([np.hstack(panels[:3]), np.hstack(panels[3:])])


def preview_bag(bag_path: str | os.PathLike[str], out_png: str | os.PathLike[str], *,
                frame: int | None = None, calibration_dir: str | os.PathLike[str] | None = None,
                recompute: bool = False, namespace: str | None = None
                ) -> tuple[Path, FrameResult, Report]:
    """Write the preview of frame ``frame`` (0-based; None: the first frame with everything
    the preview shows) as a PNG (0600; it shows a face). Refuses to overwrite a file."""
    out = Path(out_png)
    if out.exists():
        raise StereofasError(f'expected a new output file, got existing {out} (never'
                             ' overwritten)')
    if frame is not None and frame < 0:
        raise StereofasError(f'expected --frame >= 0, got {frame}')
    t0 = time.perf_counter()
    opened = open_bag(bag_path, namespace)
    try:
        session = opened.session
        recompute = recompute or calibration_dir is not None
        cal = resolve_calibration(session.folder, calibration_dir,
                                  read_extrinsics_topic(opened.bag, opened.topics))
        report = Report(notes=session.notes + cal.notes, calibration=cal.source)
        proc = FrameProcessor(cal, recompute)
        result = None
        seen = 0
        for f in iter_frames(opened, include_derived=True):
            seen += 1
            if frame is not None and f.index != frame:
                continue
            res = proc.run(f, 'arrays')
            if frame is not None or all(k in res.arrays for k in (
                    'rgb', 'ir', 'depth', 'aligned_ir', 'aligned_depth')):
                result = res
                break
        if result is None:
            if frame is not None:
                raise StereofasError(f'expected --frame in [0, {seen - 1}] for {opened.path},'
                                     f' got {frame}')
            raise StereofasError(f'expected a frame with rgb, ir and depth (or speckle) in'
                                 f' {opened.path}, got none among {seen} frames')
        img = preview_image(result.arrays)
        if result.problems:
            report.problems += result.problems
    finally:
        opened.close()
    if out.parent and not out.parent.is_dir():
        out.parent.mkdir(parents=True, exist_ok=True)
    _write_private(out, _png(img, color=True), overwrite=False)
    report.add(result)
    report.finish(t0)
    return out, result, report


# ----------------------------------------------------------------- synthetic sessions

def record_synthetic_session(folder: str | os.PathLike[str], frames: int, *,
                             metadata: SessionMetadata | None = None,
                             rig_dir: str | os.PathLike[str] | None = None,
                             config: Any = None, fps: float = 30.0, ir_encoding: str = 'mono8',
                             start_ns: int = 1_765_516_812_000_000_000,
                             copy_reference: bool = False) -> Path:
    """A session folder as ``session_recorder`` leaves it (``bag/``, ``session.yaml``,
    ``calibration/``), recorded from the synthetic camera without a ROS graph: ``frames``
    captures of rgb/, ir/ and speckle/ image_raw + camera_info under /camera, and the
    latched extrinsics, serialized with the typestore. Deterministic. Returns the bag folder.

    config: a :class:`~.synthetic.SyntheticConfig` (default: a live face at 0.5 m).
    copy_reference: also copy the reference PNG (the recorder copies only RIG_FILES).
    """
    from stereofas_ros.sources import SyntheticCamera, SyntheticConfig

    rig_path = Path(rig_dir) if rig_dir is not None else default_rig_dir()
    from stereofas_ros.camera import load_rig

    rig = load_rig(rig_path)
    cam = SyntheticCamera(rig, config or SyntheticConfig(fps=fps))
    meta = metadata or SessionMetadata.create(subject_id='synthetic-01', attack_type='live',
                                              distance_m=0.5, notes='synthetic session')
    session = Path(folder)
    _mkdir_private(session)
    t = default_typestore().types
    frames_ir = 'camera_ir_optical_frame'
    frames_rgb = 'camera_rgb_optical_frame'

    def header(stamp: int, frame_id: str) -> Any:
        return t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](
            sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000), frame_id=frame_id)

    started = datetime.now(timezone.utc)
    ns = '/camera'
    with BagWriter(session / 'bag', background=False) as bag:
        bag.set_custom_data(SESSION_KEY, meta.to_yaml())
        latched = make_qos('reliable', 'transient_local', depth=1)
        bag.add_topic(f'{ns}/{EXTRINSICS_TOPIC}', TRANSFORM, [latched])
        for rel in RAW_TOPICS:
            bag.add_topic(f'{ns}/{rel}', _msgtype(rel), [make_qos('best_effort')])
        ext = rig.T_rgb_from_ir
        q = quaternion_from_matrix(ext.R)
        tf = t[TRANSFORM](
            header=header(start_ns - 1_000_000, ext.parent), child_frame_id=ext.child,
            transform=t['geometry_msgs/msg/Transform'](
                translation=t['geometry_msgs/msg/Vector3'](x=float(ext.t[0]), y=float(ext.t[1]),
                                                          z=float(ext.t[2])),
                rotation=t['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3])))
        bag.write(f'{ns}/{EXTRINSICS_TOPIC}', start_ns - 1_000_000, encode(tf, TRANSFORM))
        period = round(1e9 / fps)
        for i in range(frames):
            f = cam.render(i)
            stamp = start_ns + i * period
            ir, speckle = f.ir, f.speckle
            if ir_encoding == 'mono16':
                ir, speckle = ir.astype(np.uint16) << 2, speckle.astype(np.uint16) << 2
            h_rgb, h_ir = header(stamp, frames_rgb), header(stamp, frames_ir)
            items = [
                ('rgb/camera_info', camera_info_message(rig.rgb, h_rgb)),
                ('rgb/image_raw', image_message(f.rgb, 'rgb8', h_rgb)),
                ('ir/camera_info', camera_info_message(rig.ir, h_ir)),
                ('ir/image_raw', image_message(ir, ir_encoding, h_ir)),
                ('speckle/camera_info', camera_info_message(rig.ir, h_ir)),
                ('speckle/image_raw', image_message(speckle, ir_encoding, h_ir)),
            ]
            for k, (rel, data) in enumerate(items):
                bag.write(f'{ns}/{rel}', stamp + 2_000_000 + k * 200_000, data)
        stats = bag.stats
    files = [rig_path / f for f in RIG_FILES.values()]
    if copy_reference:
        files.append(Path(load_projector(rig_path / RIG_FILES['projector']).reference))
    copied = copy_calibration(files, session)
    topics = {name: {'type': s.msgtype, 'count': s.count, 'dropped': 0, 'first_ns': s.first_ns,
                     'last_ns': s.last_ns} for name, s in stats.items()}
    write_session_yaml(session, meta, {
        'started': started, 'stopped': datetime.now(timezone.utc), 'bag': 'bag',
        'topics': topics, 'calibration': [str(p.relative_to(session)) for p in copied]})
    return session / 'bag'
