"""The Orbbec source's pure parts, without the SDK: the recording pre-check, frame
conversion, factory calibration, the SDK's safe configuration, the device clock, and the
one line a node gives without the SDK."""

from __future__ import annotations

import math
import struct
import sys
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
from orbbec_bag_writer import Recording, write_recording

from stereofas_ros.errors import CalibrationError, DeviceError, ImageFormatError
from stereofas_ros.sources import DeviceClock
from stereofas_ros.sources.orbbec import (
    INSTALL_HINT,
    camera_model,
    check_bag,
    colour_image,
    depth_image,
    extrinsics_from_mm,
    import_sdk,
    ir_image,
    safe_config,
)

# -- recording pre-check --------------------------------------------------------------------


@pytest.mark.parametrize('compression', ['', 'lz4'])
def test_intact_recordings_pass(tmp_path, compression):
    bag = write_recording(tmp_path / 'a.bag', Recording(frames=3, compression=compression))
    summary = check_bag(bag)
    # 3 image, 3 profile, the property and the device topics
    assert summary.chunks >= 1 and summary.connections == 8
    assert summary.compressions == (compression or 'none',)


def test_bz2_is_refused(tmp_path):
    bag = write_recording(tmp_path / 'a.bag', Recording(frames=3, compression='bz2'))
    with pytest.raises(DeviceError, match="got 'bz2'.*crashes on BZ2"):
        check_bag(bag)


@pytest.mark.parametrize('cut', [0.3, 0.7, 0.999])
def test_truncated_is_refused(tmp_path, cut):
    bag = write_recording(tmp_path / 'a.bag', Recording(frames=3))
    data = bag.read_bytes()
    bag.write_bytes(data[:int(len(data) * cut)])
    with pytest.raises(DeviceError, match='intact Orbbec recording'):
        check_bag(bag)


def test_corrupted_lz4_chunk_is_refused(tmp_path):
    bag = write_recording(tmp_path / 'a.bag', Recording(frames=3))
    data = bytearray(bag.read_bytes())
    at = data.index(b'compression=lz4')
    data[at + 300:at + 340] = bytes(40)  # inside the first chunk's compressed data
    bag.write_bytes(bytes(data))
    with pytest.raises(DeviceError, match='LZ4 chunk does not decompress|bytes where'):
        check_bag(bag)


def test_garbage_missing_and_unindexed_are_refused(tmp_path):
    junk = tmp_path / 'junk.bag'
    junk.write_bytes(b'not a bag at all' * 100)
    with pytest.raises(DeviceError, match='not a ROS1 bag'):
        check_bag(junk)
    with pytest.raises(DeviceError, match='readable recording'):
        check_bag(tmp_path / 'missing.bag')
    bag = write_recording(tmp_path / 'a.bag', Recording(frames=2))
    data = bytearray(bag.read_bytes())
    at = data.index(b'index_pos=') + len(b'index_pos=')
    data[at:at + 8] = struct.pack('<Q', 0)  # a recording that was never closed
    bag.write_bytes(bytes(data))
    with pytest.raises(DeviceError, match='not indexed'):
        check_bag(bag)


# -- frame conversion -----------------------------------------------------------------------


def test_colour_formats_give_rgb():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    assert np.array_equal(colour_image('RGB', rgb.tobytes(), 8, 6), rgb)
    assert np.array_equal(colour_image('BGR', rgb[..., ::-1].tobytes(), 8, 6), rgb)
    grey = np.full((6, 8, 3), 128, np.uint8)
    yuyv = np.dstack([np.full((6, 8), 128, np.uint8), np.full((6, 8), 128, np.uint8)])
    assert np.abs(colour_image('YUYV', yuyv.tobytes(), 8, 6).astype(int) - grey).max() <= 2
    ok, jpg = cv2.imencode('.jpg', np.full((6, 8, 3), (10, 20, 200), np.uint8))  # BGR
    out = colour_image('MJPG', jpg.tobytes(), 8, 6)
    assert np.abs(out.astype(int) - (200, 20, 10)).max() <= 6
    with pytest.raises(ImageFormatError, match='expected a 16x12 JPEG colour frame, got'):
        colour_image('MJPG', jpg.tobytes(), 16, 12)
    with pytest.raises(ImageFormatError, match='expected 144 bytes'):
        colour_image('RGB', rgb.tobytes()[:100], 8, 6)
    with pytest.raises(ImageFormatError, match='colour format'):
        colour_image('NV12', b'', 8, 6)


@pytest.mark.parametrize('bits', [8, 10, 12, 16])
def test_ir_bit_depths_become_ten_bits(bits):
    raw = np.array([[0, 1, (1 << bits) - 1, 1 << (bits - 1)]], np.uint16)
    out = ir_image('Y16', raw.tobytes(), 4, 1, bits=bits)
    shift = bits - 10
    want = raw >> shift if shift >= 0 else raw << -shift
    assert out.dtype == np.uint16 and np.array_equal(out, want)
    assert out.max() <= 1023
    y8 = ir_image('Y8', bytes([0, 7, 255, 3]), 4, 1)
    assert y8.dtype == np.uint8 and y8.tolist() == [[0, 7, 255, 3]]


def test_depth_scale_to_millimetres():
    raw = np.array([[0, 100, 4000]], np.uint16)
    assert depth_image('Z16', raw.tobytes(), 3, 1).tolist() == [[0, 100, 4000]]
    assert depth_image('Z16', raw.tobytes(), 3, 1, scale_mm=0.25).tolist() == [[0, 25, 1000]]
    with pytest.raises(ImageFormatError, match='depth format'):
        depth_image('RGB', raw.tobytes(), 3, 1)


# -- factory calibration --------------------------------------------------------------------


def test_camera_model_ros_order_and_dropped_terms():
    m, note = camera_model(300.0, 301.0, 159.5, 99.5, 320, 200,
                           (0.1, -0.2, 0.03, 0.0, 0.0, 0.0, 0.001, -0.002), 'ir')
    assert m.distortion.model.value == 'plumb_bob' and note == ''
    assert m.distortion.coeffs == (0.1, -0.2, 0.001, -0.002, 0.03)  # k1 k2 p1 p2 k3
    assert np.array_equal(m.K, [[300, 0, 159.5], [0, 301, 99.5], [0, 0, 1]])
    _, note = camera_model(300, 300, 160, 100, 320, 200, (0.1, 0, 0, 0.5, 0, -0.25, 0, 0), 'rgb')
    assert 'k4=0.5' in note and 'k6=-0.25' in note and 'k5' not in note
    with pytest.raises(CalibrationError):
        camera_model(0, 300, 160, 100, 320, 200, (0,) * 8, 'rgb')


def test_extrinsics_millimetres_to_metres_and_float32_rotation():
    a = math.radians(3.0)
    r = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    ext = extrinsics_from_mm(r.astype(np.float32).ravel(), (-25.0, 0.5, 1.25))
    np.testing.assert_allclose(ext.translation, (-0.025, 0.0005, 0.00125))
    np.testing.assert_allclose(ext.R, r, atol=1e-7)
    assert abs(np.linalg.det(ext.R) - 1) < 1e-12
    assert (ext.parent, ext.child) == ('camera_rgb_optical_frame', 'camera_ir_optical_frame')
    with pytest.raises(CalibrationError):
        extrinsics_from_mm((2, 0, 0, 0, 1, 0, 0, 0, 1), (0, 0, 0))  # not snapped into one


# -- the SDK's configuration and its absence -----------------------------------------------


def test_safe_config_has_no_network_enumeration_and_no_logs(tmp_path):
    template = tmp_path / 'OrbbecSDKConfig.xml'
    template.write_text('<Config><Log><FileLogLevel>1</FileLogLevel><ConsoleLogLevel>3'
                        '</ConsoleLogLevel></Log><Device><EnumerateNetDevice>true'
                        '</EnumerateNetDevice></Device></Config>')
    root = ET.fromstring(safe_config(template, tmp_path / 'log'))
    assert root.findtext('Device/EnumerateNetDevice') == 'false'
    assert root.findtext('Log/ConsoleLogLevel') == '5'
    assert root.findtext('Log/FileLogLevel') == '2'  # warnings, into the folder below
    assert root.findtext('Log/OutputDir') == str(tmp_path / 'log')
    with pytest.raises(DeviceError, match='SDK configuration'):
        safe_config(tmp_path / 'missing.xml', tmp_path)


def test_without_the_sdk_one_line_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, 'pyorbbecsdk', None)  # import fails as if absent
    with pytest.raises(DeviceError) as err:
        import_sdk()
    msg = str(err.value)
    assert msg.startswith(INSTALL_HINT) and 'pip install --no-deps pyorbbecsdk2==2.1.2' in msg
    assert '\n' not in msg


def test_driver_without_the_sdk_cannot_start_and_says_why(monkeypatch, ros_context):
    from rclpy.parameter import Parameter

    from stereofas_ros.nodes.camera_driver import CameraDriver

    monkeypatch.setitem(sys.modules, 'pyorbbecsdk', None)
    with pytest.raises(DeviceError, match='pip install --no-deps pyorbbecsdk2==2.1.2'):
        CameraDriver(context=ros_context,
                     parameter_overrides=[Parameter('source', value='orbbec')])


# -- device clock ---------------------------------------------------------------------------


def test_clock_keeps_device_intervals_and_follows_drift():
    rng = np.random.default_rng(3)
    clock = DeviceClock(window_s=5.0)
    period = 1e9 / 30
    drift = 150e-6  # the device clock runs 150 ppm fast
    errors, steps, last = [], [], None
    for i in range(30 * 600):  # ten minutes at 30 fps
        true_ns = 5e9 + i * period  # host time of the exposure
        device_ns = int(1e12 + i * period * (1 + drift))
        host_ns = int(true_ns + 2e6 + rng.exponential(3e6))  # 2 ms + jitter to arrive
        stamp = clock.stamp(device_ns, host_ns)
        assert stamp <= host_ns  # never later than the frame's arrival
        errors.append(stamp - true_ns)
        if last is not None:
            steps.append(stamp - last)
        last = stamp
    errors_ms = np.array(errors[300:]) / 1e6
    # the transfer delay's floor (2 ms) stays, the jitter (mean 3 ms) and the drift
    # (90 ms over 10 min) do not
    assert 1.0 < errors_ms.min() and errors_ms.max() < 3.5
    steps_ms = np.array(steps) / 1e6
    assert np.median(np.abs(steps_ms - period * (1 + drift) / 1e6)) < 0.01
    assert np.all(steps_ms > 0) and clock.anchors == 1


def test_clock_reanchors_on_a_jump_and_scales_by_rate():
    clock = DeviceClock(rate=4.0)
    host, dev = 10**12, 5 * 10**9
    stamps = [clock.stamp(dev + i * 40_000_000, host + i * 10_000_000) for i in range(5)]
    assert np.diff(stamps).tolist() == [10_000_000] * 4  # 40 ms of device time at rate 4
    later = clock.stamp(dev, host + 60_000_000)  # the playback looped: device time back
    assert clock.anchors == 2 and later == host + 60_000_000
    with pytest.raises(ValueError):
        DeviceClock(rate=0)


def test_clock_steps_are_the_device_steps_to_the_nanosecond_at_epoch_times():
    # device stamps in epoch microseconds (as a recording's are) are ~1.4e18 ns: a float
    # division by the rate would round each one by up to ~128 ns
    clock = DeviceClock(rate=4.0)
    dev0, host0 = 1_372_881_130_013_564_000 * 4, 1_766_000_000_000_000_000
    device = [dev0 + round(i * 1e9 / 30 / 1000) * 1000 for i in range(30)]
    stamps = [clock.stamp(d, host0 + (d - dev0) // 4 + 2_000_000) for d in device]
    assert np.diff(stamps).tolist() == (np.diff(device) // 4).tolist()
