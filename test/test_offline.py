"""`stereofas process / export / preview`: offline depth + D2C on a session bag recorded from
the synthetic camera in the test. process's outputs are compared message by message with what
the live speckle_depth and d2c_aligner nodes publish when the same recorded messages are
played to them."""

from __future__ import annotations

import csv
import os
import re
import shutil
import stat
import struct
import subprocess
import sys
import threading
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from conftest import read_bag_messages, wait_until
from rosbags.rosbag2 import Reader

from stereofas_ros.align import DepthToColor, make_rgbi
from stereofas_ros.camera import (
    Extrinsics,
    default_rig_dir,
    load_extrinsics,
    load_rig,
    save_extrinsics,
)
from stereofas_ros.contract import ALIGNED_TOPICS, CAMERA_INFO, IMAGE
from stereofas_ros.offline import (
    LABEL_H,
    FrameGrouper,
    decode,
    header_stamp_ns,
    process_bag,
    record_synthetic_session,
)
from stereofas_ros.pipeline import PipelineParams, image_array
from stereofas_ros.session import SessionMetadata, read_session_yaml

FRAMES = 24
NS = '/camera'
RAW = ('rgb/image_raw', 'rgb/camera_info', 'ir/image_raw', 'ir/camera_info',
       'speckle/image_raw', 'speckle/camera_info')
OUTPUTS = ('depth/image_raw', 'depth/camera_info', *ALIGNED_TOPICS)
META = SessionMetadata.create(subject_id='subj-42', attack_type='print', pai_id='A4-gloss',
                              distance_m=0.5, notes='offline test')


# ------------------------------------------------------------------------------ helpers

def cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'stereofas_ros.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def by_stamp(msgs: list[tuple[int, bytes]]) -> dict[int, bytes]:
    return {header_stamp_ns(raw): raw for _, raw in msgs}


def img(raw: bytes, encodings=('16UC1', 'mono8', 'mono16', '8UC4', 'rgb8')) -> np.ndarray:
    return image_array(decode(raw, IMAGE), encodings)


def custom_data(bag: Path) -> dict[str, str]:
    """metadata.yaml's custom_data, as ``ros2 bag`` reads it."""
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return dict(info.get('custom_data') or {})


def assert_private(root: Path) -> None:
    for p in [root, *root.rglob('*')]:
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode == (0o700 if p.is_dir() else 0o600), (p, oct(mode))


def compare_depth(a: np.ndarray, b: np.ndarray) -> None:
    """Within 1 mm where valid in both; validity identical on >= 99.9 % of the pixels."""
    assert a.shape == b.shape and a.dtype == b.dtype == np.uint16
    both = (a > 0) & (b > 0)
    assert both.sum() > 0.3 * a.size
    assert np.abs(a[both].astype(int) - b[both].astype(int)).max() <= 1
    assert np.mean((a > 0) == (b > 0)) >= 0.999


@pytest.fixture(scope='module')
def session(tmp_path_factory) -> Path:
    """A session folder as the recorder leaves it (no reference PNG in calibration/)."""
    return record_synthetic_session(tmp_path_factory.mktemp('offline') / 'session', FRAMES,
                                    metadata=META)


@pytest.fixture(scope='module')
def processed(session, tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp('processed') / 'reprocessed' / 'bag'
    proc = cli('process', session, out, '--jobs', '2')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, proc


# ------------------------------------------------------------------------------ process

def test_process_outputs_every_frame_with_the_input_stamps(session, processed):
    out, proc = processed
    src, got = read_bag_messages(session), read_bag_messages(out)
    stamps = sorted(header_stamp_ns(r) for _, r in src[f'{NS}/speckle/image_raw'])
    assert len(stamps) == FRAMES
    for rel in OUTPUTS:
        assert sorted(header_stamp_ns(r) for _, r in got[f'{NS}/{rel}']) == stamps, rel
    # In time order in the file (computed outputs right after their frame's inputs).
    from mcap.reader import make_reader

    with open(out / 'bag.mcap', 'rb') as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times) and len(times) == 1 + FRAMES * (len(RAW) + len(OUTPUTS))
    # Raw topics are copied as they are: same bytes, same log times.
    for rel in (*RAW, 'extrinsics/ir_to_rgb'):
        assert got[f'{NS}/{rel}'] == src[f'{NS}/{rel}'], rel
    # The messages the nodes would publish: names, types, encodings, frames.
    with Reader(out) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
    for rel in OUTPUTS:
        assert types[f'{NS}/{rel}'] == (IMAGE if rel.endswith('image_raw') else CAMERA_INFO)
    first = {rel: decode(got[f'{NS}/{rel}'][0][1], IMAGE if rel.endswith('image_raw')
                         else CAMERA_INFO) for rel in OUTPUTS}
    assert (first['depth/image_raw'].encoding, first['depth/image_raw'].width,
            first['depth/image_raw'].height) == ('16UC1', 640, 400)
    assert first['depth/image_raw'].header.frame_id == 'camera_ir_optical_frame'
    for rel in ALIGNED_TOPICS:
        assert first[rel].header.frame_id == 'camera_rgb_optical_frame', rel
    assert first['aligned/rgbi/image_raw'].encoding == '8UC4'
    assert first['aligned/ir/image_raw'].encoding == 'mono8'
    rig = load_rig(default_rig_dir())
    np.testing.assert_array_equal(first['aligned/camera_info'].k, rig.rgb.K.ravel())
    np.testing.assert_array_equal(first['depth/camera_info'].k, rig.ir.K.ravel())
    # The depth is right (synthetic ground truth), the RGBI holds the RGB and aligned IR.
    from stereofas_ros.sources import SyntheticCamera, SyntheticConfig

    truth = SyntheticCamera(rig, SyntheticConfig()).render(FRAMES - 1)
    depth = img(by_stamp(got[f'{NS}/depth/image_raw'])[stamps[-1]])
    inner = cv2.erode(truth.face_mask.astype(np.uint8), np.ones((11, 11), np.uint8)) > 0
    face = inner & (depth > 0)  # the face without its outline (occlusion edges)
    assert face.sum() > 0.9 * inner.sum()
    gt = truth.depth_ir_mm[face].astype(float)
    assert np.mean(np.abs(depth[face] - gt) <= 0.01 * gt) > 0.97
    rgbi = img(by_stamp(got[f'{NS}/aligned/rgbi/image_raw'])[stamps[-1]])
    np.testing.assert_array_equal(rgbi[..., :3], truth.rgb)
    np.testing.assert_array_equal(
        rgbi[..., 3], img(by_stamp(got[f'{NS}/aligned/ir/image_raw'])[stamps[-1]]))
    # Session metadata: custom data, session.yaml and the calibration used, beside the bag.
    assert SessionMetadata.from_yaml(custom_data(out)['stereofas.session']) == META
    meta, extra = read_session_yaml(out.parent)
    assert meta == META and extra['processed']['frames'] == FRAMES
    assert extra['topics'][f'{NS}/aligned/depth/image_raw']['count'] == FRAMES
    cal = out.parent / 'calibration'
    assert sorted(p.name for p in cal.iterdir()) == [
        'extrinsics.yaml', 'ir.yaml', 'projector.yaml', 'reference.png', 'rgb.yaml']
    assert load_rig(cal) == replace(load_rig(default_rig_dir()), projector=load_rig(
        cal).projector)
    assert (cal / 'reference.png').read_bytes() == (default_rig_dir() / 'reference.png'
                                                   ).read_bytes()
    assert_private(out.parent)
    # The session kept no reference image: the fallback is named, not silent.
    assert 'no reference image' in proc.stderr
    assert re.search(r'processed 24 frames \(0\.80 s of session\) in [\d.]+ s: [\d.]+x real'
                     r' time', proc.stdout), proc.stdout



class Replay:
    """Publishes a bag's serialized messages as they are (reliable; the extrinsics latched)
    and collects what the depth and aligner nodes publish."""

    def __init__(self, context, bag: Path) -> None:
        from geometry_msgs.msg import TransformStamped
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import CameraInfo, Image

        self.node = Node('offline_replay', context=context)
        reliable = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.messages = read_bag_messages(bag)
        self.pubs = {}
        for topic in self.messages:
            if topic.endswith('ir_to_rgb'):
                self.pubs[topic] = self.node.create_publisher(TransformStamped, topic, latched)
            else:
                typ = Image if topic.endswith('image_raw') else CameraInfo
                self.pubs[topic] = self.node.create_publisher(typ, topic, reliable)
        self.lock = threading.Lock()
        self.got: dict[str, dict[int, bytes]] = {rel: {} for rel in OUTPUTS}
        for rel in OUTPUTS:
            typ = Image if rel.endswith('image_raw') else CameraInfo
            self.node.create_subscription(typ, f'{NS}/{rel}',
                                          lambda raw, r=rel: self._add(r, raw), reliable,
                                          raw=True)

    def _add(self, rel: str, raw: bytes) -> None:
        with self.lock:
            self.got[rel][header_stamp_ns(raw)] = raw

    def has(self, stamp: int) -> bool:
        with self.lock:
            return all(stamp in self.got[rel] for rel in OUTPUTS)

    def frames(self) -> list[list[tuple[int, str, bytes]]]:
        """The capture groups in bag order: [(log time, topic, raw)] per stamp."""
        groups: dict[int, list] = {}
        for topic, msgs in self.messages.items():
            if topic.endswith('ir_to_rgb'):
                continue
            for ts, raw in msgs:
                groups.setdefault(header_stamp_ns(raw), []).append((ts, topic, raw))
        return [sorted(groups[s]) for s in sorted(groups)]


def test_process_equals_the_live_nodes_on_the_same_messages(session, processed, ros_context,
                                                            spinner):
    from rclpy.parameter import Parameter

    from stereofas_ros.nodes.d2c_aligner import D2CAligner
    from stereofas_ros.nodes.speckle_depth import SpeckleDepthNode

    out, _ = processed
    sub = [Parameter('sub_qos.reliability', value='reliable'),
           Parameter('sub_qos.depth', value=50)]
    depth_node = spinner.add(SpeckleDepthNode(context=ros_context, parameter_overrides=sub))
    aligner = spinner.add(D2CAligner(context=ros_context, parameter_overrides=sub))
    replay = Replay(ros_context, session)
    spinner.add(replay.node)
    replay.pubs[f'{NS}/extrinsics/ir_to_rgb'].publish(
        replay.messages[f'{NS}/extrinsics/ir_to_rgb'][0][1])
    wanted = [replay.pubs[f'{NS}/{rel}'] for rel in ('speckle/image_raw', 'speckle/camera_info',
                                                     'rgb/image_raw', 'ir/image_raw',
                                                     'rgb/camera_info')]
    assert wait_until(lambda: all(p.get_subscription_count() for p in wanted)
                      and aligner.extrinsics is not None, timeout=15.0)
    groups = replay.frames()
    assert len(groups) == FRAMES
    for group in groups:  # one capture at a time: nothing is dropped, nothing reordered
        for _, topic, raw in group:
            replay.pubs[topic].publish(raw)
        stamp = header_stamp_ns(group[0][2])
        assert wait_until(lambda s=stamp: replay.has(s), timeout=30.0), (
            stamp, depth_node.rejected, aligner.rejected)
    offline = {rel: by_stamp(msgs) for rel, msgs in
               ((rel, read_bag_messages(out)[f'{NS}/{rel}']) for rel in OUTPUTS)}
    for rel in OUTPUTS:
        assert sorted(offline[rel]) == sorted(replay.got[rel]), rel
    for stamp in sorted(replay.got['depth/image_raw']):
        for rel in ('depth/image_raw', 'aligned/depth/image_raw'):
            compare_depth(img(offline[rel][stamp]), img(replay.got[rel][stamp]))
        for rel in ('aligned/ir/image_raw', 'aligned/rgbi/image_raw'):
            a, b = decode(offline[rel][stamp], IMAGE), decode(replay.got[rel][stamp], IMAGE)
            assert (a.encoding, a.width, a.height, a.header) == (b.encoding, b.width, b.height,
                                                                 b.header), rel
            valid = img(offline['aligned/depth/image_raw'][stamp]) > 0
            assert np.mean(img(offline[rel][stamp])[valid] == img(replay.got[rel][stamp])[
                valid]) >= 0.999, rel
        for rel in ('depth/image_raw', 'aligned/depth/image_raw'):
            a, b = decode(offline[rel][stamp], IMAGE), decode(replay.got[rel][stamp], IMAGE)
            assert (a.encoding, a.step, a.is_bigendian, a.header) == (
                b.encoding, b.step, b.is_bigendian, b.header), rel
        for rel in ('depth/camera_info', 'aligned/camera_info'):
            a, b = (decode(m[stamp], CAMERA_INFO) for m in (offline[rel], replay.got[rel]))
            assert a.header == b.header and (a.width, a.height) == (b.width, b.height), rel
            assert a.distortion_model == b.distortion_model, rel
            for f in ('d', 'k', 'r', 'p'):
                np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def _shm_segments() -> set[str]:
    shm = Path('/dev/shm')
    return {p.name for p in shm.iterdir() if p.name.startswith('psm_')} if shm.is_dir() \
        else set()


def test_process_results_do_not_depend_on_how_they_travel(session, processed, tmp_path,
                                                           monkeypatch):
    """--jobs 2 moves frames and results through shared memory, or through the pipes when
    they do not fit: the same bag as one process, and no shared memory left behind."""
    from stereofas_ros.offline import pool

    before = _shm_segments()
    one = process_bag(session, tmp_path / 'one' / 'bag', jobs=1)
    monkeypatch.setattr(pool, 'SLOT_BYTES', 64_000)  # no frame fits: the pipes
    piped = process_bag(session, tmp_path / 'piped' / 'bag', jobs=2)
    assert one.frames == piped.frames == FRAMES
    ref = read_bag_messages(processed[0])  # --jobs 2 through shared memory
    for out in ('one', 'piped'):
        assert read_bag_messages(tmp_path / out / 'bag') == ref, out
    assert _shm_segments() <= before


def test_process_with_another_calibration(session, processed, tmp_path):
    """A rig whose extrinsics are shifted 1 cm along x moves the aligned image by f t / z."""
    rig_dir = tmp_path / 'rig'
    shutil.copytree(default_rig_dir(), rig_dir)
    base = load_extrinsics(rig_dir / 'extrinsics.yaml')
    shifted = Extrinsics.create(base.R, base.t + np.array([0.01, 0.0, 0.0]))
    save_extrinsics(rig_dir / 'extrinsics.yaml', shifted)
    out = tmp_path / 'shifted' / 'bag'
    report = process_bag(session, out, calibration_dir=rig_dir, jobs=2)  # in-process
    assert report.frames == report.aligned_frames == FRAMES
    assert 'rig folder' in report.calibration
    ref_out, _ = processed
    a, b = read_bag_messages(ref_out), read_bag_messages(out)
    rig = load_rig(rig_dir)
    aligner = DepthToColor(rig.ir, rig.rgb, shifted)
    shifts = []
    for (_, d_ref), (_, d_new), (_, al_ref), (_, al_new) in zip(
            a[f'{NS}/depth/image_raw'], b[f'{NS}/depth/image_raw'],
            a[f'{NS}/aligned/depth/image_raw'], b[f'{NS}/aligned/depth/image_raw'],
            strict=True):
        depth = img(d_new)
        np.testing.assert_array_equal(depth, img(d_ref))  # same projector: same depth
        new, old = img(al_new), img(al_ref)
        np.testing.assert_array_equal(new, aligner.align(depth).depth_mm)
        assert np.mean(new != old) > 0.05
        face_new, face_old = (new > 0) & (new < 560), (old > 0) & (old < 560)
        shifts.append(np.nonzero(face_new)[1].mean() - np.nonzero(face_old)[1].mean())
    z = 0.5
    expected = rig.rgb.intrinsics.fx * 0.01 / z  # ~10 px to the right
    assert 0.7 * expected < np.median(shifts) < 1.3 * expected, (shifts, expected)
    # The metadata is carried over; the calibration used is copied beside the bag.
    assert SessionMetadata.from_yaml(custom_data(out)['stereofas.session']) == META
    meta, extra = read_session_yaml(out.parent)
    assert meta == META and str(rig_dir) in extra['processed']['calibration_source']
    assert load_extrinsics(out.parent / 'calibration' / 'extrinsics.yaml') == shifted
    assert_private(out.parent)


def test_process_never_overwrites(session, processed, tmp_path):
    out, _ = processed
    before = sorted((p, p.stat().st_mtime_ns) for p in out.parent.rglob('*'))
    proc = cli('process', session, out)
    assert proc.returncode == 2 and str(out) in proc.stderr and 'Traceback' not in proc.stderr
    # A new bag beside an existing session.yaml would clobber it: refused too.
    proc = cli('process', session, out.parent / 'bag2')
    assert proc.returncode == 2 and 'session.yaml' in proc.stderr, proc.stderr
    assert not (out.parent / 'bag2').exists()
    assert sorted((p, p.stat().st_mtime_ns) for p in out.parent.rglob('*')) == before


def test_mono16_ir_gives_mono16_aligned_ir_and_10_bit_rgbi(tmp_path):
    bag = record_synthetic_session(tmp_path / 's16', 3, ir_encoding='mono16',
                                   copy_reference=True, pipeline=PipelineParams())
    report = process_bag(bag, tmp_path / 'out' / 'bag', jobs=1)
    assert report.aligned_frames == 3 and not report.notes
    got = read_bag_messages(tmp_path / 'out' / 'bag')
    ir_msg = decode(got[f'{NS}/aligned/ir/image_raw'][0][1], IMAGE)
    assert ir_msg.encoding == 'mono16'
    ir = image_array(ir_msg, ('mono16',))
    rgbi = img(got[f'{NS}/aligned/rgbi/image_raw'][0][1])
    np.testing.assert_array_equal(rgbi[..., 3], np.minimum(ir >> 2, 255))
    rgb = img(got[f'{NS}/rgb/image_raw'][0][1])
    np.testing.assert_array_equal(rgbi, make_rgbi(rgb, ir, 10))


# ------------------------------------------------------------------------------- export

def read_png(path: Path) -> np.ndarray:
    out = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert out is not None, path
    return out


def test_export_computes_the_aligned_data_when_the_bag_has_none(session, processed,
                                                                 tmp_path):
    out = tmp_path / 'dataset'
    proc = cli('export', session, out)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        'calibration', 'depth', 'index.csv', 'ir', 'rgb', 'rgbi', 'session.yaml']
    with open(out / 'index.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == FRAMES
    assert list(rows[0]) == ['frame', 'stamp_ns', 'subject_id', 'attack_type', 'pai_id', 'rgb',
                             'ir', 'depth', 'rgbi', 'aligned']
    stamps = sorted(by_stamp(read_bag_messages(session)[f'{NS}/rgb/image_raw']))
    assert [int(r['stamp_ns']) for r in rows] == stamps
    assert [int(r['frame']) for r in rows] == list(range(FRAMES))
    assert {(r['subject_id'], r['attack_type'], r['pai_id'], r['aligned']) for r in rows} == {
        ('subj-42', 'print', 'A4-gloss', 'computed')}
    for name in ('rgb', 'ir', 'depth', 'rgbi'):
        assert len(list((out / name).iterdir())) == FRAMES
    ref = {rel: by_stamp(read_bag_messages(processed[0])[f'{NS}/{rel}']) for rel in (
        'aligned/depth/image_raw', 'aligned/ir/image_raw', 'rgb/image_raw')}
    for r in (rows[0], rows[-1]):
        rgb, ir = read_png(out / r['rgb']), read_png(out / r['ir'])
        depth, rgbi = read_png(out / r['depth']), read_png(out / r['rgbi'])
        assert (rgb.dtype, rgb.shape) == (np.uint8, (480, 640, 3))
        assert (ir.dtype, ir.shape) == (np.uint8, (480, 640))
        assert (depth.dtype, depth.shape) == (np.uint16, (480, 640))
        assert (rgbi.dtype, rgbi.shape) == (np.uint8, (480, 640, 4))
        stamp = int(r['stamp_ns'])
        np.testing.assert_array_equal(cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB),
                                      img(ref['rgb/image_raw'][stamp]))
        np.testing.assert_array_equal(depth, img(ref['aligned/depth/image_raw'][stamp]))
        np.testing.assert_array_equal(ir, img(ref['aligned/ir/image_raw'][stamp]))
        np.testing.assert_array_equal(rgbi[..., 3], ir)  # alpha = IR960
        np.testing.assert_array_equal(rgbi[..., :3], rgb)  # BGR(A) on disk, as PNG stores it
        assert Path(r['rgb']).name == f'{int(r["frame"]):06d}_{stamp}.png'
    meta, extra = read_session_yaml(out)
    assert meta == META and extra['export']['frames'] == FRAMES
    assert sorted(p.name for p in (out / 'calibration').iterdir()) == [
        'extrinsics.yaml', 'ir.yaml', 'projector.yaml', 'reference.png', 'rgb.yaml']
    assert_private(out)
    # A non-empty folder is refused (never overwritten silently); --force writes into it.
    before = (out / 'index.csv').read_bytes()
    proc = cli('export', session, out)
    assert proc.returncode == 2 and str(out) in proc.stderr and '--force' in proc.stderr
    assert (out / 'index.csv').read_bytes() == before


def test_export_uses_the_recorded_aligned_topics(processed, tmp_path):
    bag, _ = processed
    out = tmp_path / 'dataset'
    proc = cli('export', bag, out, '--raw', '--jobs', '1')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    with open(out / 'index.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == FRAMES and {r['aligned'] for r in rows} == {'recorded'}
    assert {'ir_raw', 'speckle_raw', 'depth_raw'} <= set(rows[0])
    got = read_bag_messages(bag)
    rgbi = by_stamp(got[f'{NS}/aligned/rgbi/image_raw'])
    depth = by_stamp(got[f'{NS}/aligned/depth/image_raw'])
    depth_ir = by_stamp(got[f'{NS}/depth/image_raw'])
    for r in rows[::7]:
        stamp = int(r['stamp_ns'])
        np.testing.assert_array_equal(read_png(out / r['depth']), img(depth[stamp]))
        np.testing.assert_array_equal(cv2.cvtColor(read_png(out / r['rgbi']),
                                                   cv2.COLOR_BGRA2RGBA), img(rgbi[stamp]))
        raw_depth = read_png(out / r['depth_raw'])
        assert raw_depth.shape == (400, 640)
        np.testing.assert_array_equal(raw_depth, img(depth_ir[stamp]))
    assert read_session_yaml(out)[0] == META
    assert_private(out)


# ------------------------------------------------------------------------------ preview

def test_preview_has_six_labelled_non_empty_panels(processed, session, tmp_path):
    for bag in (session, processed[0]):
        out = tmp_path / f'{bag.parent.name}.png'
        proc = cli('preview', bag, out, '--frame', '5')
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert 'frame 5' in proc.stdout
        pic = read_png(out)
        assert pic.shape == (2 * (480 + LABEL_H), 3 * 640, 3)
        assert stat.S_IMODE(out.stat().st_mode) == 0o600
        for row in range(2):
            for col in range(3):
                y0 = row * (480 + LABEL_H)
                label = pic[y0:y0 + LABEL_H, col * 640:(col + 1) * 640]
                body = pic[y0 + LABEL_H:y0 + LABEL_H + 480, col * 640:(col + 1) * 640]
                assert label.std() > 5, ('label', row, col)  # text on the strip
                assert body.std() > 10, ('panel', row, col)
    # The default frame is the first complete one; a frame out of range is a clear error.
    assert cli('preview', session, tmp_path / 'default.png').returncode == 0
    proc = cli('preview', session, tmp_path / 'x.png', '--frame', '99')
    assert proc.returncode == 2 and '[0, 23]' in proc.stderr, proc.stderr
    proc = cli('preview', session, out)
    assert proc.returncode == 2 and 'existing' in proc.stderr  # never overwritten


# ---------------------------------------------------------------------- damaged bags

@pytest.fixture(scope='module')
def broken(session, tmp_path_factory) -> dict[str, tuple[Path, Path]]:
    """name -> (bag to open, the file the error must name)."""
    root = tmp_path_factory.mktemp('broken')
    mcap = session / 'bag.mcap'
    data = mcap.read_bytes()
    out = {}
    for name, change in (('truncated', lambda d: d[:len(d) // 2]),
                         ('garbage', lambda d: np.random.default_rng(3).bytes(300_000))):
        bag = root / name / 'bag'
        shutil.copytree(session, bag)
        (bag / 'bag.mcap').write_bytes(change(data))
        out[name] = (bag, bag / 'bag.mcap')
    no_meta = root / 'no_meta' / 'bag'
    shutil.copytree(session, no_meta)
    (no_meta / 'metadata.yaml').unlink()
    out['missing metadata.yaml'] = (no_meta, no_meta / 'metadata.yaml')
    bad = root / 'bad_chunk' / 'bag'
    shutil.copytree(session, bad)
    (bad / 'bag.mcap').write_bytes(damage_a_chunk(data))
    out['damaged chunk'] = (bad, bad / 'bag.mcap')
    return out


def damage_a_chunk(data: bytes) -> bytes:
    """The MCAP with the first record of its middle chunk claiming 1 TB: the file's start,
    summary and footer are intact, the damage shows only when that chunk is read."""
    pos, chunks = 8, []
    while pos + 9 <= len(data) and data[pos] != 0x0F:  # up to DataEnd
        if data[pos] == 0x06:
            chunks.append(pos)
        pos += 9 + struct.unpack_from('<Q', data, pos + 1)[0]
    assert len(chunks) > 4
    body = chunks[len(chunks) // 2] + 9
    compression_len = struct.unpack_from('<I', data, body + 28)[0]
    record = body + 32 + compression_len + 8
    out = bytearray(data)
    struct.pack_into('<Q', out, record + 1, 2**40)
    return bytes(out)


@pytest.mark.parametrize('case', ['truncated', 'garbage', 'missing metadata.yaml',
                                  'damaged chunk'])
def test_damaged_bags_give_a_clear_error(broken, case, tmp_path):
    bag, culprit = broken[case]
    for command, out in (('process', tmp_path / 'p' / 'bag'), ('export', tmp_path / 'e'),
                         ('preview', tmp_path / 'v.png')):
        proc = cli(command, bag, out, *(['--frame', '20'] if command == 'preview' else []))
        assert 'Traceback' not in proc.stderr, (command, proc.stderr)
        if case == 'damaged chunk':  # fails its CRC: skipped with a warning, never used
            assert proc.returncode == 0, (command, proc.stdout, proc.stderr)
            assert f'stereofas {command}: warning: {culprit}: chunk at byte' in proc.stderr
            assert 'CRC mismatch; skipped' in proc.stderr, (command, proc.stderr)
            continue
        assert proc.returncode == 2, (command, proc.stdout, proc.stderr)
        assert str(culprit) in proc.stderr or str(bag) in proc.stderr, (command, proc.stderr)
        last = proc.stderr.strip().splitlines()[-1]  # after the progress lines
        assert last.startswith(f'stereofas {command}: error: '), proc.stderr
        if command == 'process':
            assert not out.exists() and not out.parent.exists()  # nothing left behind


def test_not_a_bag(tmp_path):
    (tmp_path / 'empty').mkdir()
    for command in ('process', 'export', 'preview'):
        proc = cli(command, tmp_path / 'empty', tmp_path / 'o' / 'x')
        assert proc.returncode == 2 and str(tmp_path / 'empty') in proc.stderr
        assert 'Traceback' not in proc.stderr


# --------------------------------------------------------------------------- grouping

def _msg(stamp: int) -> bytes:
    return b'\x00\x01\x00\x00' + (stamp // 10**9).to_bytes(4, 'little') + (
        stamp % 10**9).to_bytes(4, 'little') + b'\x00' * 8


def test_frame_grouper_orders_by_stamp_and_survives_drops_and_repeats():
    g = FrameGrouper({'a', 'b', 'c'})
    out = []
    seq = [('a', 1), ('b', 1), ('a', 2), ('c', 1), ('b', 2),  # 1 complete
           ('a', 3), ('c', 3), ('b', 3),  # 2 lost its c: out once c moved past it
           ('a', 3), ('b', 1), ('a', 4)]  # a repeat and a late message are not grouped
    for i, (rel, s) in enumerate(seq):
        out += g.push(rel, 100 + i, _msg(s * 10**9))
    out += g.flush()
    assert [(f.index, f.stamp_ns // 10**9, sorted(f.messages)) for f in out] == [
        (0, 1, ['a', 'b', 'c']), (1, 2, ['a', 'b']), (2, 3, ['a', 'b', 'c']), (3, 4, ['a'])]
    assert g.late == 2
    assert out[0].log_ns == 103  # the latest log time among its messages
    with pytest.raises(Exception, match='header'):
        g.push('a', 0, b'\x00\x01')


def test_core_offline_imports_no_ros():
    code = ('import sys, stereofas_ros.offline; '
            'print(sorted(m for m in sys.modules if m.startswith("rclpy") or '
            'm.endswith("_msgs")))')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          env=dict(os.environ))
    assert proc.returncode == 0 and proc.stdout.strip() == '[]', proc.stdout + proc.stderr
