"""source: orbbec through the real Orbbec SDK (pyorbbecsdk2), on recordings this test writes
(test/orbbec_bag_writer.py), always inside a network namespace with loopback only."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from orbbec_bag_writer import Recording, Stream, frame_pixels, write_recording
from orbbec_netns import SKIP, run_probe

pytestmark = [pytest.mark.skipif(bool(SKIP), reason=SKIP), pytest.mark.timeout(120)]
F32 = 1e-6  # the SDK stores calibration as float32


def _rot_y(deg: float) -> tuple[float, ...]:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return (c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)


def test_playback_frames_calibration_bits_and_pairing(tmp_path):
    rec = Recording(
        ir=Stream(176, 104, 'Y16', (151.0, 152.5, 87.25, 51.75),
                  (0.031, -0.012, 0.004, 0.0, 0.0, 0.0, 0.0006, -0.0003), bits=12),
        colour=Stream(192, 144, 'RGB', (170.0, 171.0, 95.5, 71.5),
                      (0.11, -0.06, 0.002, 0.0, 0.0, 0.0, 0.0012, -0.0011)),
        frames=8, rotation=_rot_y(2.0), translation_mm=(-24.5, 1.25, -0.75),
        stamps_us=[1_700_000_000_000_000 + i * 33_000 + (i % 3) * 400 for i in range(8)])
    bag = write_recording(tmp_path / 'rec.bag', rec)
    cwd = tmp_path / 'cwd'
    cwd.mkdir()
    out = run_probe(cwd, 'source', str(bag), '4', '1')

    caps = out['captures']
    # the SDK's frame sync drops the first frameset of a playback; every later one arrives
    assert len(out['captures']) >= rec.frames - 1, out
    written = rec.stamps()
    for c in caps:
        i = written.index(c['t'] // 1000)  # a device time that was written ...
        assert c['depth'] == [rec.depth_mm0 + 10 * i]  # ... with its own depth,
        assert c['rgb00'] == [i, 0, 200]  # colour,
        ir = frame_pixels(rec, 'ir', i)
        assert c['ir00'] == i >> 2 and c['ir_max'] == int(ir.max()) >> 2  # and 12 -> 10 bits
        assert c['ir_dtype'] == 'uint16' and c['speckle_is_ir']
        assert c['ir_shape'] == [104, 176] and c['rgb_shape'] == [144, 192, 3]
    assert [c['t'] for c in caps] == sorted({c['t'] for c in caps})  # one per capture
    assert 'end of the recording' in out['end']

    for name, st in (('ir', rec.ir), ('rgb', rec.colour)):
        m = out[name]
        assert m['size'] == [st.width, st.height] and m['model'] == 'plumb_bob'
        np.testing.assert_allclose(m['K'], st.K, atol=F32)
        k1, k2, k3, _, _, _, p1, p2 = st.D
        np.testing.assert_allclose(m['D'], [k1, k2, p1, p2, k3], atol=F32)  # ROS order
    np.testing.assert_allclose(out['R'], rec.rotation, atol=1e-6)
    np.testing.assert_allclose(out['t'], np.array(rec.translation_mm) / 1000.0, atol=1e-8)
    assert out['notes'] == []
    assert 'live device' in out['laser']
    assert out['interfaces'] == ['lo']  # the SDK ran with no network to reach
    assert out['cwd_files'] == []  # no ./Log, nothing else written where it ran


def test_dropped_rational_terms_y8_ir_and_bgr_colour_without_depth(tmp_path):
    rec = Recording(ir=Stream(128, 80, 'Y8', (120.0, 120.0, 63.5, 39.5), bits=8),
                    colour=Stream(128, 96, 'BGR', (110.0, 110.0, 63.5, 47.5),
                                  (0.1, 0.02, 0.0, 0.004, 0.0, 0.0, 0.0, 0.0)),
                    depth=False, frames=6)
    bag = write_recording(tmp_path / 'y8.bag', rec)
    out = run_probe(tmp_path, 'source', str(bag), '4', '0')
    assert len(out['captures']) >= rec.frames - 1
    for c in out['captures']:
        i = rec.stamps().index(c['t'] // 1000)
        assert c['ir_dtype'] == 'uint8' and c['ir00'] == i and c['depth'] is None
        assert c['rgb00'] == [i, 0, 200]  # BGR came out in RGB order
    dropped, no_extrinsic = out['notes']
    assert 'k4=0.004' in dropped
    # a recording without a depth stream has no depth->colour extrinsic: none is made up
    assert 'no IR-to-colour extrinsic' in no_extrinsic and out['t'] is None


def test_loop_plays_the_recording_again(tmp_path):
    rec = Recording(frames=5)
    bag = write_recording(tmp_path / 'rec.bag', rec)
    out = run_probe(tmp_path, 'source', str(bag), '4', '1', '10')
    times = [c['t'] // 1000 for c in out['captures']]
    assert len(times) == 10 and out['end'] == ''
    restart = next(k for k in range(1, 10) if times[k] < times[k - 1])  # back to the start
    assert set(times[:restart]) <= set(rec.stamps()) and set(times[restart:]) <= set(
        rec.stamps())
    assert restart >= rec.frames - 1
    for c in out['captures']:  # and every capture still carries its own frames
        assert c['depth'] == [rec.depth_mm0 + 10 * rec.stamps().index(c['t'] // 1000)]


def _node(tmp_path, bag, params, seconds=2.0):
    return run_probe(tmp_path, 'node', str(bag), json.dumps(params), str(seconds))


def test_driver_publishes_one_stamp_per_capture_and_the_device_depth(tmp_path):
    rec = Recording(frames=10)
    bag = write_recording(tmp_path / 'rec.bag', rec)
    out = _node(tmp_path, bag, {'depth.source': 'device', 'orbbec.rate': 4.0,
                                'ir.encoding': 'mono16'})
    t = out['topics']
    n = len(t['rgb'])
    assert n >= rec.frames - 1, out['stderr']
    stamps = [m[0] for m in t['rgb']]
    for topic in ('ir', 'speckle', 'depth', 'rgb_info', 'ir_info', 'depth_info'):
        assert [m[0] for m in t[topic]] == stamps, topic  # the same stamp for one capture
    depth_values = [m[2] for m in t['depth']]
    first = (depth_values[0][0] - rec.depth_mm0) // 10
    assert depth_values == [[rec.depth_mm0 + 10 * (first + k)] for k in range(n)]
    # stamp = device time / playback rate 4 + offset, the offset being the lowest transfer
    # delay seen so far (sources.clock): it never rises, so no arrival jitter reaches a stamp,
    # and it falls only where a frame came through faster than all before it
    device_ns = np.array(rec.stamps()[first:first + n], dtype=np.int64) * 1000
    offsets = np.array(stamps, dtype=np.int64) - device_ns // 4
    assert np.all(np.diff(offsets) <= 0), np.diff(offsets)
    assert np.all(np.diff(stamps) > 0)
    # how far the offset falls is the load's (a first frame 6 ms late on a busy machine), not
    # the clock's: no bound on it here
    assert {m[1] for m in t['depth']} == {'16UC1'} and {m[1] for m in t['ir']} == {'mono16'}
    assert t['depth'][0][3] == 'camera_ir_optical_frame'
    fx, fy, cx, cy = rec.ir.K
    np.testing.assert_allclose(t['ir_info'][0][1], [fx, 0, cx, 0, fy, cy, 0, 0, 1], atol=F32)
    k1, k2, k3, _, _, _, p1, p2 = rec.ir.D
    np.testing.assert_allclose(t['ir_info'][0][2], [k1, k2, p1, p2, k3], atol=F32)
    assert t['rgb_info'][0][3] == [rec.colour.width, rec.colour.height]
    assert t['depth_info'][0][1:] == t['ir_info'][0][1:]
    ext = t['extrinsics'][0]
    np.testing.assert_allclose(ext[0], np.array(rec.translation_mm) / 1000.0, atol=1e-8)
    assert ext[1:] == ['camera_rgb_optical_frame', 'camera_ir_optical_frame']
    assert out['laser'][0] is False and 'live device' in out['laser'][1]
    assert out['interfaces'] == ['lo'] and out['cwd_files'] == ['rec.bag']


def test_a_bz2_recording_is_refused_and_the_node_lives(tmp_path):
    """The SDK segfaults on BZ2 chunks: the file never reaches it (damaged files:
    test_orbbec_units.py checks the same pre-check on truncated and corrupted bags)."""
    bag = write_recording(tmp_path / 'bad.bag', Recording(frames=4, compression='bz2'))
    out = _node(tmp_path, bag, {}, seconds=1.0)  # the process returns: no segfault
    assert out['source_open'] is False and 'BZ2' in out['source_error']
    assert out['topics'].get('rgb', []) == []
    assert out['laser'][0] is False and 'no source' in out['laser'][1]
    assert 'no orbbec source' in out['stderr']


def test_acquisition_aligns_the_device_depth_and_records_the_choice(tmp_path):
    bag = write_recording(tmp_path / 'rec.bag', Recording(frames=10))
    out = _node(tmp_path, bag, {'node': 'acquisition', 'depth.source': 'device',
                                'orbbec.rate': 2.0, 'pipeline.queue_size': 30,
                                'autostart': True,
                                'output_dir': str(tmp_path / 'sessions'),
                                'subject_id': 's-1'}, seconds=2.5)
    import yaml

    (session,) = (tmp_path / 'sessions').iterdir()
    doc = yaml.safe_load((session / 'session.yaml').read_text())
    assert doc['source'] == {'kind': 'orbbec', 'depth': 'device', 'playback_file': str(bag)}
    counts = {t: v['count'] for t, v in doc['topics'].items()}
    n = counts['/camera/rgb/image_raw']
    assert n >= 9, out['stderr']  # every capture but the SDK's first went through
    assert counts['/camera/depth/image_raw'] == counts['/camera/aligned/depth/image_raw'] == n
    # the session's calibration is the device's (the factory calibration in use)
    ext = yaml.safe_load((session / 'calibration' / 'extrinsics.yaml').read_text())
    np.testing.assert_allclose(ext['translation'], [-0.025, 0.0015, 0.0005], atol=1e-8)
    ir = yaml.safe_load((session / 'calibration' / 'ir.yaml').read_text())
    assert ir['image_width'] == 160 and ir['camera_matrix']['data'][0] == 145.0
    depth = out['topics']['depth']  # what a subscriber saw: the recording's depth (mm)
    assert depth and all(m[2] == [400 + 10 * ((m[2][0] - 400) // 10)] for m in depth)
    assert all(m[2][-1] >= 400 for m in out['topics'].get('aligned/depth', []))
