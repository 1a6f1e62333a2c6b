"""Message <-> numpy / core conversions: images, stamps, camera_info, transforms."""

from __future__ import annotations

import array
import math
import sys

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, Image

from stereofas_ros.camera import CameraModel, Distortion, Extrinsics, Intrinsics
from stereofas_ros.errors import CalibrationError, ImageFormatError
from stereofas_ros.ros.conversions import (
    ENCODINGS,
    camera_info_from_model,
    extrinsics_from_transform,
    image_to_numpy,
    matrix_from_quaternion,
    model_from_camera_info,
    ns_to_stamp,
    numpy_to_image,
    quaternion_from_matrix,
    stamp_to_ns,
    transform_from_extrinsics,
)

HOST_BIG = sys.byteorder == 'big'


def _extreme_image(encoding: str, h: int = 5, w: int = 7) -> np.ndarray:
    """A test image whose values include the dtype's limits, with distinct channels."""
    fmt = ENCODINGS[encoding]
    shape = (h, w) if fmt.channels == 1 else (h, w, fmt.channels)
    n = int(np.prod(shape))
    if fmt.dtype.kind == 'f':
        fi = np.finfo(np.float32)
        special = [fi.max, fi.min, fi.tiny, -0.0, np.inf, -np.inf, np.nan, 1e-45, 0.1]
        vals = np.concatenate([special, np.linspace(-1e3, 1e3, n)])[:n]
    else:
        ii = np.iinfo(fmt.dtype)
        vals = np.concatenate([[ii.max, ii.min, ii.max - 1, 1], np.arange(n) * 7919 % ii.max])[:n]
    return np.asarray(vals).astype(fmt.dtype).reshape(shape)


def _raw_image(encoding: str, height: int, width: int, step: int, data: bytes,
               bigendian: bool = HOST_BIG) -> Image:
    msg = Image(height=height, width=width, encoding=encoding, step=step,
                is_bigendian=bigendian)
    msg.data = array.array('B', data)
    return msg


# ----------------------------------------------------------------------------------- images

@pytest.mark.parametrize('encoding', sorted(ENCODINGS))
def test_image_round_trip_is_exact(encoding):
    img = _extreme_image(encoding)
    msg = numpy_to_image(img, encoding, stamp=1_500_000_123, frame_id='cam')
    fmt = ENCODINGS[encoding]
    assert isinstance(msg.data, array.array)
    assert (msg.height, msg.width, msg.encoding) == (5, 7, encoding)
    assert msg.step == 7 * fmt.channels * fmt.dtype.itemsize
    assert len(msg.data) == msg.step * msg.height
    assert msg.is_bigendian == HOST_BIG
    assert msg.header.frame_id == 'cam'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_123)
    out = image_to_numpy(msg)
    assert out.dtype == fmt.dtype and out.shape == img.shape
    np.testing.assert_array_equal(out, img)
    assert out.tobytes() == img.tobytes()  # bit-exact, -0.0 and infinities included


def test_channel_layout_matches_numpy_order():
    img = np.zeros((2, 3, 3), np.uint8)
    img[..., 0], img[..., 1], img[..., 2] = 10, 20, 30
    msg = numpy_to_image(img, 'rgb8')
    assert bytes(msg.data[:6]) == bytes([10, 20, 30, 10, 20, 30])


def test_image_to_numpy_is_a_zero_copy_view():
    img = _extreme_image('16UC1')
    msg = numpy_to_image(img, '16UC1')
    out = image_to_numpy(msg)
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))
    assert out.flags.writeable  # array.array data: the view is writeable
    out[0, 0] = 1234
    assert np.frombuffer(msg.data, np.uint16)[0] == 1234


def test_bytes_data_gives_a_read_only_view():
    data = bytes(range(12))

    class Msg:  # the shape of a message deserialised by another library (data is bytes)
        height, width, step, encoding, is_bigendian = 3, 4, 4, 'mono8', False

    Msg.data = data
    out = image_to_numpy(Msg)
    assert not out.flags.writeable
    assert np.shares_memory(out, np.frombuffer(data, np.uint8))
    np.testing.assert_array_equal(out.ravel(), np.arange(12))


def test_numpy_to_image_copies_and_accepts_non_contiguous_input():
    base = _extreme_image('rgb8', 6, 8)
    view = base[::2, 1::2]
    msg = numpy_to_image(view, 'rgb8')
    base[:] = 0
    np.testing.assert_array_equal(image_to_numpy(msg), _extreme_image('rgb8', 6, 8)[::2, 1::2])


@pytest.mark.parametrize('encoding', ['rgb8', 'mono16', '32FC1', '8UC4'])
def test_padded_step_is_skipped_without_copy(encoding):
    img = _extreme_image(encoding, 4, 5)
    fmt = ENCODINGS[encoding]
    row = img.reshape(4, -1).view(np.uint8).reshape(4, -1)
    pad = 3
    padded = np.concatenate([row, np.full((4, pad), 0xAB, np.uint8)], axis=1)
    msg = _raw_image(encoding, 4, 5, row.shape[1] + pad, padded.tobytes())
    out = image_to_numpy(msg)
    assert out.shape == img.shape and out.dtype == fmt.dtype
    np.testing.assert_array_equal(out.view(np.uint8), img.view(np.uint8))
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))


@pytest.mark.parametrize('encoding', ['mono16', '16UC1', '32FC1'])
def test_foreign_byte_order_is_decoded(encoding):
    img = _extreme_image(encoding)
    foreign = '<' if HOST_BIG else '>'
    data = img.astype(img.dtype.newbyteorder(foreign)).tobytes()
    assert data != img.tobytes()
    msg = _raw_image(encoding, 5, 7, 7 * img.itemsize, data, bigendian=not HOST_BIG)
    out = image_to_numpy(msg)
    assert out.dtype == img.dtype and out.dtype.isnative
    assert out.tobytes() == img.tobytes()


def test_big_endian_mono16_known_values():
    msg = _raw_image('mono16', 1, 2, 4, bytes([0x01, 0x02, 0xFF, 0xFE]), bigendian=True)
    np.testing.assert_array_equal(image_to_numpy(msg), [[0x0102, 0xFFFE]])
    msg = _raw_image('32FC1', 1, 1, 4, bytes([0x3F, 0xC0, 0x00, 0x00]), bigendian=True)
    assert image_to_numpy(msg)[0, 0] == np.float32(1.5)


def test_big_endian_flag_is_irrelevant_for_bytes():
    msg = _raw_image('rgb8', 1, 1, 3, bytes([1, 2, 3]), bigendian=True)
    out = image_to_numpy(msg)
    assert np.shares_memory(out, np.frombuffer(msg.data, np.uint8))
    np.testing.assert_array_equal(out, [[[1, 2, 3]]])


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'encoding': 'yuv422'}, r"expected an encoding in .*got 'yuv422'"),
    ({'data': bytes(11)}, r'expected 12 bytes of data .*got 11'),
    ({'data': bytes(13)}, r'expected 12 bytes of data .*got 13'),
    ({'step': 3}, r'expected step >= 4 .*got 3'),
    ({'height': 0, 'data': b''}, r'expected a positive image size, got 4x0'),
    ({'width': 0, 'step': 0, 'data': b''}, r'expected a positive image size, got 0x3'),
])
def test_bad_image_messages_raise(kwargs, match):
    fields = {'encoding': 'mono8', 'height': 3, 'width': 4, 'step': 4, 'data': bytes(12)}
    fields.update(kwargs)
    msg = _raw_image(fields['encoding'], fields['height'], fields['width'], fields['step'],
                     fields['data'])
    with pytest.raises(ImageFormatError, match=match):
        image_to_numpy(msg)


def test_step_too_small_for_multibyte_pixels():
    msg = _raw_image('mono16', 2, 4, 6, bytes(12))
    with pytest.raises(ImageFormatError, match=r'expected step >= 8 .*got 6'):
        image_to_numpy(msg)


def test_expected_encodings():
    msg = numpy_to_image(np.zeros((2, 2), np.uint8), 'mono8')
    assert image_to_numpy(msg, expected_encodings=('mono8', 'mono16')).shape == (2, 2)
    match = r"expected an encoding in \['16UC1'\], got 'mono8'"
    with pytest.raises(ImageFormatError, match=match):
        image_to_numpy(msg, expected_encodings={'16UC1'})


@pytest.mark.parametrize(('arr', 'encoding', 'match'), [
    (np.zeros((2, 2, 3), np.uint16), 'rgb8', 'expected dtype uint8 for rgb8, got uint16'),
    (np.zeros((2, 2), np.uint8), 'rgb8', r'expected shape \(H, W, 3\) for rgb8, got \(2, 2\)'),
    (np.zeros((2, 2, 4), np.uint8), 'rgb8', r'expected shape \(H, W, 3\) .*got \(2, 2, 4\)'),
    (np.zeros((2, 2), np.int16), 'mono16', 'expected dtype uint16 for mono16, got int16'),
    (np.zeros((2, 2, 1), np.uint16), '16UC1', r'expected shape \(H, W\) .*got \(2, 2, 1\)'),
    (np.zeros((2, 2), np.float64), '32FC1', 'expected dtype float32 for 32FC1, got float64'),
    (np.zeros((2, 2, 3), np.uint8), '8UC4', r'expected shape \(H, W, 4\) .*got \(2, 2, 3\)'),
    (np.zeros(4, np.uint8), 'mono8', r'expected shape \(H, W\) for mono8, got \(4,\)'),
    (np.zeros((0, 3), np.uint8), 'mono8', 'expected a positive image size, got 3x0'),
    (np.zeros((2, 2), np.uint8), 'jpeg', "expected an encoding in .*got 'jpeg'"),
])
def test_bad_arrays_raise(arr, encoding, match):
    with pytest.raises(ImageFormatError, match=match):
        numpy_to_image(arr, encoding)


def test_non_native_byte_order_array_is_written_in_host_order():
    img = _extreme_image('mono16')
    foreign = img.astype(img.dtype.newbyteorder('<' if HOST_BIG else '>'))
    msg = numpy_to_image(foreign, 'mono16')
    assert msg.is_bigendian == HOST_BIG
    np.testing.assert_array_equal(image_to_numpy(msg), img)


# ----------------------------------------------------------------------------------- stamps

@given(st.integers(min_value=-(2**31) * 10**9, max_value=(2**31 - 1) * 10**9 + 999_999_999))
def test_stamp_round_trip(ns):
    stamp = ns_to_stamp(ns)
    assert 0 <= stamp.nanosec < 10**9
    assert stamp_to_ns(stamp) == ns


def test_stamp_values_and_forms():
    assert (ns_to_stamp(12_000_000_345).sec, ns_to_stamp(12_000_000_345).nanosec) == (12, 345)
    assert ns_to_stamp(np.int64(5)).nanosec == 5
    t = Time(sec=3, nanosec=4)
    assert numpy_to_image(np.zeros((1, 1), np.uint8), 'mono8', stamp=t).header.stamp == t
    assert numpy_to_image(np.zeros((1, 1), np.uint8), 'mono8').header.stamp == Time()
    with pytest.raises(ValueError, match='int32'):
        ns_to_stamp(2**31 * 10**9)
    with pytest.raises(TypeError):
        ns_to_stamp(1.5)


# ------------------------------------------------------------------------------ camera info

@st.composite
def camera_models(draw):
    width = draw(st.integers(1, 4096))
    height = draw(st.integers(1, 4096))
    pos = st.floats(1.0, 1e4, allow_nan=False)
    intr = Intrinsics(draw(pos), draw(pos), draw(st.floats(0.0, float(width))),
                      draw(st.floats(0.0, float(height))), width, height)
    model = draw(st.sampled_from(['plumb_bob', 'rational_polynomial']))
    n = 5 if model == 'plumb_bob' else 8
    coeffs = draw(st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n))
    rvec = np.array(draw(st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3)))
    rect = tuple(cv2.Rodrigues(rvec)[0].ravel().tolist())
    proj = None
    if draw(st.booleans()):
        proj = tuple(draw(st.lists(st.floats(-1e4, 1e4), min_size=12, max_size=12)))
    return CameraModel(intr, Distortion.create(model, coeffs), 'cam', rect, proj)


@settings(max_examples=100, deadline=None)
@given(camera_models())
def test_camera_info_round_trip(model):
    msg = camera_info_from_model(model, stamp=7, frame_id='camera_rgb_optical_frame')
    assert msg.header.frame_id == 'camera_rgb_optical_frame'
    assert stamp_to_ns(msg.header.stamp) == 7
    assert (msg.width, msg.height) == (model.width, model.height)
    assert msg.distortion_model == model.distortion.model.value
    assert (msg.binning_x, msg.binning_y) == (0, 0)
    assert (msg.roi.x_offset, msg.roi.y_offset, msg.roi.width, msg.roi.height) == (0, 0, 0, 0)
    np.testing.assert_array_equal(np.reshape(msg.k, (3, 3)), model.K)
    np.testing.assert_array_equal(np.reshape(msg.p, (3, 4)), model.P)
    back = model_from_camera_info(msg, name='cam')
    assert back.intrinsics == model.intrinsics
    assert back.distortion == model.distortion
    assert back.name == 'cam'
    np.testing.assert_array_equal(back.R, model.R)
    np.testing.assert_array_equal(back.P, model.P)


def test_empty_distortion_means_none():
    msg = camera_info_from_model(CameraModel(Intrinsics(500, 500, 320, 240, 640, 480)))
    msg.d, msg.distortion_model = [], ''
    model = model_from_camera_info(msg)
    assert model.distortion.is_zero and model.distortion.model.value == 'plumb_bob'
    assert model.projection is not None and model.P[0, 0] == 500


def _good_info() -> CameraInfo:
    model = CameraModel(Intrinsics(500.0, 510.0, 320.0, 240.0, 640, 480),
                        Distortion.create('plumb_bob', [0.1, -0.05, 0.001, 0.002, 0.01]))
    return camera_info_from_model(model)


def _with_k(k):
    msg = _good_info()
    msg.k = np.asarray(k, dtype=np.float64)
    return msg


def _with(**fields):
    msg = _good_info()
    for key, value in fields.items():
        setattr(msg, key, value)
    return msg


@pytest.mark.parametrize(('msg', 'match'), [
    (_with_k(np.zeros(9)), r'expected K = \[\[fx, 0, cx\]'),
    (_with_k([math.nan, 0, 320, 0, 510, 240, 0, 0, 1]), 'expected a finite K'),
    (_with_k([500, 0, 320, 0, 510, math.inf, 0, 0, 1]), 'expected a finite K'),
    (_with_k([500, 3, 320, 0, 510, 240, 0, 0, 1]), 'expected K'),
    (_with_k([0, 0, 320, 0, 510, 240, 0, 0, 1]), 'expected positive focal lengths'),
    (_with_k([-500, 0, 320, 0, 510, 240, 0, 0, 1]), 'expected positive focal lengths'),
    (_with(d=[0.1, 0.2, 0.3]), 'expected 5 coefficients for plumb_bob, got 3'),
    (_with(d=[0.0] * 6), 'expected 5 coefficients for plumb_bob, got 6'),
    (_with(distortion_model='rational_polynomial'), 'expected 8 coefficients'),
    (_with(d=[math.nan, 0, 0, 0, 0]), 'expected finite distortion coefficients'),
    (_with(distortion_model='equidistant'), "expected distortion model in .*'equidistant'"),
    (_with(width=0), 'expected a positive image size, got 0x480'),
    (_with(height=0), 'expected a positive image size, got 640x0'),
    (_with(p=np.full(12, math.nan)), 'expected finite R and P'),
])
def test_bad_camera_info_raises(msg, match):
    with pytest.raises(CalibrationError, match=match):
        model_from_camera_info(msg)


# ------------------------------------------------------------------------------- transforms

def _axis_angle_matrix(axis, angle):
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return cv2.Rodrigues((axis * angle).reshape(3, 1))[0], axis


axes = st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
    lambda v: np.linalg.norm(v) > 1e-3)
angles = st.one_of(st.floats(0.0, math.pi),
                   st.floats(math.pi - 1e-6, math.pi),  # near 180 degrees
                   st.floats(0.0, 1e-6))                # near identity
translations = st.lists(st.floats(-10.0, 10.0), min_size=3, max_size=3)


@settings(max_examples=300, deadline=None)
@given(axes, angles, translations)
def test_transform_round_trip(axis, angle, t):
    r, unit_axis = _axis_angle_matrix(axis, angle)
    ext = Extrinsics.create(r, t, parent='camera_rgb_optical_frame',
                            child='camera_ir_optical_frame')
    msg = transform_from_extrinsics(ext, stamp=42)
    assert msg.header.frame_id == 'camera_rgb_optical_frame'
    assert msg.child_frame_id == 'camera_ir_optical_frame'
    assert stamp_to_ns(msg.header.stamp) == 42
    tr, rot = msg.transform.translation, msg.transform.rotation
    np.testing.assert_array_equal([tr.x, tr.y, tr.z], ext.t)
    q = np.array([rot.x, rot.y, rot.z, rot.w])
    # independent check: q = +-(axis sin(a/2), cos(a/2))
    expected = np.append(unit_axis * math.sin(angle / 2), math.cos(angle / 2))
    assert min(np.abs(q - expected).max(), np.abs(q + expected).max()) < 1e-9
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12 and q[3] >= 0
    back = extrinsics_from_transform(msg)
    assert (back.parent, back.child) == (ext.parent, ext.child)
    np.testing.assert_allclose(back.R, ext.R, atol=1e-9, rtol=0)
    np.testing.assert_array_equal(back.t, ext.t)


@pytest.mark.parametrize('diag', [(1, -1, -1), (-1, 1, -1), (-1, -1, 1)])
def test_exact_180_degree_rotations(diag):
    r = np.diag(np.asarray(diag, dtype=np.float64))
    q = quaternion_from_matrix(r)
    np.testing.assert_allclose(np.abs(q), [*(np.asarray(diag) > 0), 0.0], atol=1e-15)
    np.testing.assert_allclose(matrix_from_quaternion(q), r, atol=1e-15)


def test_quaternion_is_normalised_on_the_way_in():
    msg = TransformStamped()
    msg.header.frame_id, msg.child_frame_id = 'a', 'b'
    # 90 degrees about z, its norm 1.0001 (rounding): normalised
    msg.transform.rotation.z = msg.transform.rotation.w = math.sqrt(0.5) * 1.0001
    ext = extrinsics_from_transform(msg)
    np.testing.assert_allclose(ext.R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    assert (ext.parent, ext.child) == ('a', 'b')


def test_quaternion_far_from_unit_is_refused_not_normalised():
    """Issue 14: a quaternion of norm 4.24 is a bug upstream, not rounding."""
    msg = TransformStamped()
    msg.transform.rotation.z = msg.transform.rotation.w = 3.0
    with pytest.raises(CalibrationError, match=r'expected a unit quaternion \(norm 1 \+- '
                       r'0.001\), got norm 4.24264'):
        extrinsics_from_transform(msg)


@pytest.mark.parametrize('quat', [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0),
                                  (0.0, math.inf, 0.0, 1.0)])
def test_bad_quaternion_raises(quat):
    msg = TransformStamped()
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = quat
    with pytest.raises(CalibrationError, match='expected a finite non-zero quaternion'):
        extrinsics_from_transform(msg)


def test_non_finite_translation_raises():
    msg = TransformStamped()
    msg.transform.translation.x = math.nan
    with pytest.raises(CalibrationError, match='expected finite extrinsics'):
        extrinsics_from_transform(msg)


def test_paper_extrinsics_round_trip():
    r = cv2.Rodrigues(np.array([[0.002], [-0.004], [0.001]]))[0]
    ext = Extrinsics.create(r, [-9.84032e-3, 1.15723e-6, -5.68239e-4])
    back = extrinsics_from_transform(transform_from_extrinsics(ext))
    np.testing.assert_allclose(back.matrix, ext.matrix, atol=1e-12, rtol=0)
    assert (back.parent, back.child) == ('camera_rgb_optical_frame', 'camera_ir_optical_frame')
