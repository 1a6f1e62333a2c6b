"""Calibration files: ROS camera YAML, extrinsics and projector YAML, atomic writes, the rig."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

from stereofas_ros.camera import (
    CameraModel,
    Distortion,
    DistortionModel,
    Extrinsics,
    Intrinsics,
    Projector,
    Rig,
    camera_model_from_dict,
    camera_model_to_dict,
    camera_model_to_yaml,
    default_rig_dir,
    load_camera_model,
    load_extrinsics,
    load_projector,
    load_rig,
    save_camera_model,
    save_extrinsics,
    save_projector,
    save_rig,
)
from stereofas_ros.camera import files as calib_io
from stereofas_ros.errors import CalibrationError
from stereofas_ros.files import atomic_write_text

# A file exactly as ROS camera_calibration / camera_calibration_parsers write it (C++ writer
# style: "0." and "1." literals, exponent floats, flow sequences with inner spaces).
ROS_CAMERA_YAML = """\
image_width: 1280
image_height: 800
camera_name: narrow_stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [ 1123.45678, 0., 641.2345, 0., 1121.98765, 399.8765, 0., 0., 1. ]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [ -0.0512345, 0.0498765, 1.2345e-04, -6.789e-05, 0. ]
rectification_matrix:
  rows: 3
  cols: 3
  data: [ 0.99998, -0.00123, 0.00456, 0.00124, 0.99999, -0.00234, -0.00456, 0.00235,
      0.99998 ]
projection_matrix:
  rows: 3
  cols: 4
  data: [ 1100.5, 0., 640.25, -44.02, 0., 1100.5, 400.75, 0., 0., 0., 1., 0. ]
"""

ROS_KEYS = ['image_width', 'image_height', 'camera_name', 'camera_matrix', 'distortion_model',
            'distortion_coefficients', 'rectification_matrix', 'projection_matrix']


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding='utf-8')
    return path


def model() -> CameraModel:
    return CameraModel(
        Intrinsics(612.125, 611.5, 318.25, 241.75, 640, 480),
        Distortion.create('plumb_bob', (0.0595024, -0.0776618, -0.000618483, 0.0, 6.60556e-5)),
        name='rgb',
        projection=(600.0, 0.0, 320.0, 0.0, 0.0, 600.0, 240.0, 0.0, 0.0, 0.0, 1.0, 0.0),
    )


# --------------------------------------------------------------------- camera YAML

def test_parse_hand_written_ros_camera_yaml(tmp_path):
    cam = load_camera_model(write(tmp_path / 'left.yaml', ROS_CAMERA_YAML))
    assert cam.name == 'narrow_stereo/left'
    assert (cam.width, cam.height) == (1280, 800)
    i = cam.intrinsics
    assert (i.fx, i.fy, i.cx, i.cy) == (1123.45678, 1121.98765, 641.2345, 399.8765)
    assert cam.distortion.model is DistortionModel.PLUMB_BOB
    assert cam.distortion.coeffs == (-0.0512345, 0.0498765, 1.2345e-04, -6.789e-05, 0.0)
    assert cam.rectification == (0.99998, -0.00123, 0.00456, 0.00124, 0.99999, -0.00234,
                                 -0.00456, 0.00235, 0.99998)
    np.testing.assert_array_equal(
        cam.P, [[1100.5, 0.0, 640.25, -44.02], [0.0, 1100.5, 400.75, 0.0], [0.0, 0.0, 1.0, 0.0]]
    )
    np.testing.assert_array_equal(
        cam.K, [[1123.45678, 0.0, 641.2345], [0.0, 1121.98765, 399.8765], [0.0, 0.0, 1.0]]
    )


def test_parse_rational_polynomial_and_four_coefficient_plumb_bob(tmp_path):
    text = ROS_CAMERA_YAML.replace(
        'distortion_model: plumb_bob', 'distortion_model: rational_polynomial'
    ).replace('cols: 5\n  data: [ -0.0512345, 0.0498765, 1.2345e-04, -6.789e-05, 0. ]',
              'cols: 8\n  data: [ 0.1, 0.2, 0.003, 0.004, 0.5, 0.6, 0.7, 0.8 ]')
    cam = load_camera_model(write(tmp_path / 'rp.yaml', text))
    assert cam.distortion.model is DistortionModel.RATIONAL_POLYNOMIAL
    assert cam.distortion.coeffs == (0.1, 0.2, 0.003, 0.004, 0.5, 0.6, 0.7, 0.8)
    text4 = ROS_CAMERA_YAML.replace(
        'cols: 5\n  data: [ -0.0512345, 0.0498765, 1.2345e-04, -6.789e-05, 0. ]',
        'cols: 4\n  data: [ -0.05, 0.04, 0.001, 0.002 ]')
    cam4 = load_camera_model(write(tmp_path / 'pb4.yaml', text4))
    assert cam4.distortion.coeffs == (-0.05, 0.04, 0.001, 0.002, 0.0)


def test_camera_yaml_round_trip_is_identical(tmp_path):
    first = load_camera_model(write(tmp_path / 'a.yaml', ROS_CAMERA_YAML))
    save_camera_model(tmp_path / 'b.yaml', first)
    second = load_camera_model(tmp_path / 'b.yaml')
    assert second == first
    save_camera_model(tmp_path / 'c.yaml', second)
    assert (tmp_path / 'c.yaml').read_text() == (tmp_path / 'b.yaml').read_text()
    # and from a model built in code (no projection given -> [K | 0] written and read back)
    m = model()
    assert camera_model_from_dict(yaml.safe_load(camera_model_to_yaml(m))) == m
    plain = CameraModel(Intrinsics(500.0, 500.0, 319.5, 239.5, 640, 480), name='plain')
    back = camera_model_from_dict(yaml.safe_load(camera_model_to_yaml(plain)))
    np.testing.assert_array_equal(back.P, plain.P)
    assert back.intrinsics == plain.intrinsics and back.distortion == plain.distortion


def test_camera_yaml_output_has_the_ros_layout():
    text = camera_model_to_yaml(model())
    data = yaml.safe_load(text)
    assert list(data) == ROS_KEYS
    top_level = [ln.split(':')[0] for ln in text.splitlines() if ln and not ln.startswith(' ')]
    assert top_level == ROS_KEYS
    for key, (rows, cols) in {'camera_matrix': (3, 3), 'distortion_coefficients': (1, 5),
                              'rectification_matrix': (3, 3),
                              'projection_matrix': (3, 4)}.items():
        assert list(data[key]) == ['rows', 'cols', 'data']
        assert (data[key]['rows'], data[key]['cols']) == (rows, cols)
        assert len(data[key]['data']) == rows * cols
        assert all(isinstance(v, float) for v in data[key]['data'])
    assert isinstance(data['image_width'], int) and isinstance(data['image_height'], int)
    assert data['distortion_model'] == 'plumb_bob'
    assert data['camera_name'] == 'rgb'
    # matrices are flow sequences on one line, like the ROS writer's
    assert '  data: [612.125, 0.0, 318.25, 0.0, 611.5, 241.75, 0.0, 0.0, 1.0]' in text
    assert camera_model_to_dict(model())['distortion_coefficients']['data'] == [
        0.0595024, -0.0776618, -0.000618483, 0.0, 6.60556e-5]


def _without(key: str) -> str:
    data = yaml.safe_load(ROS_CAMERA_YAML)
    del data[key]
    return yaml.safe_dump(data, sort_keys=False)


def _with(key: str, value) -> str:
    data = yaml.safe_load(ROS_CAMERA_YAML)
    data[key] = value
    return yaml.safe_dump(data, sort_keys=False)


BAD_CAMERA_FILES = {
    'no_camera_matrix': _without('camera_matrix'),
    'no_distortion': _without('distortion_coefficients'),
    'no_width': _without('image_width'),
    'no_height': _without('image_height'),
    'K_8_values': _with('camera_matrix', {'rows': 3, 'cols': 3, 'data': [1.0] * 8}),
    'P_9_values': _with('projection_matrix', {'rows': 3, 'cols': 3, 'data': [1.0] * 9}),
    'R_4_values': _with('rectification_matrix', {'rows': 2, 'cols': 2, 'data': [1.0] * 4}),
    'plumb_bob_6': _with('distortion_coefficients', {'rows': 1, 'cols': 6, 'data': [0.0] * 6}),
    'K_zeros': _with('camera_matrix', {'rows': 3, 'cols': 3, 'data': [0.0] * 9}),
    'K_zero_focal': _with('camera_matrix', {'rows': 3, 'cols': 3,
                                            'data': [0.0, 0, 320, 0, 500, 240, 0, 0, 1]}),
    'K_nan': ROS_CAMERA_YAML.replace('1123.45678', '.nan'),
    'D_nan': ROS_CAMERA_YAML.replace('-0.0512345', '.nan'),
    'P_nan': ROS_CAMERA_YAML.replace('640.25', '.nan'),
    'R_inf': ROS_CAMERA_YAML.replace('0.99999', '.inf'),
    'K_text': ROS_CAMERA_YAML.replace('1123.45678', 'focal'),
    'K_not_matrix': _with('camera_matrix', [500.0, 0, 320, 0, 500, 240, 0, 0, 1]),
    'zero_width': _with('image_width', 0),
    'width_text': _with('image_width', 'wide'),
    'unknown_model': _with('distortion_model', 'kannala_brandt'),
    'not_yaml': 'image_width: [640\ncamera_matrix: {rows: 3\n',
    'a_list': '- 640\n- 480\n',
    'a_scalar': 'just a string\n',
    'empty': '',
}


@pytest.mark.parametrize('case', sorted(BAD_CAMERA_FILES))
def test_bad_camera_files_raise_calibration_error_naming_the_file(tmp_path, case):
    path = write(tmp_path / f'{case}.yaml', BAD_CAMERA_FILES[case])
    with pytest.raises(CalibrationError) as exc:
        load_camera_model(path)
    assert str(path) in str(exc.value)
    assert 'expected' in str(exc.value)


def test_missing_camera_file_raises_calibration_error_naming_the_file(tmp_path):
    path = tmp_path / 'nope' / 'ir.yaml'
    with pytest.raises(CalibrationError) as exc:
        load_camera_model(path)
    assert str(path) in str(exc.value)


def test_save_camera_model_refuses_an_invalid_model(tmp_path):
    bad = CameraModel(Intrinsics(-1.0, 500.0, 320.0, 240.0, 640, 480))
    with pytest.raises(CalibrationError):
        save_camera_model(tmp_path / 'bad.yaml', bad)
    assert not (tmp_path / 'bad.yaml').exists()


# ------------------------------------------------------------ extrinsics / projector

def test_extrinsics_yaml_round_trip(tmp_path):
    ext = Extrinsics.create([0.01, -0.02, 0.003], [-0.00984032, 1.15723e-6, -0.000568239])
    path = save_extrinsics(tmp_path / 'extrinsics.yaml', ext)
    back = load_extrinsics(path)
    assert back == ext
    data = yaml.safe_load(path.read_text())
    assert data['parent'] == 'camera_rgb_optical_frame'
    assert data['child'] == 'camera_ir_optical_frame'
    assert len(data['rotation']) == 9 and len(data['translation']) == 3
    assert data['translation'] == [-0.00984032, 1.15723e-6, -0.000568239]
    other = Extrinsics.create(np.eye(3), [1.0, 2.0, 3.0], parent='world', child='cam')
    assert load_extrinsics(save_extrinsics(tmp_path / 'o.yaml', other)) == other


@pytest.mark.parametrize('text', [
    'rotation: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n',  # no translation
    'rotation: [1, 0, 0, 0, 1, 0, 0, 0]\ntranslation: [0, 0, 0]\n',
    'rotation: [2, 0, 0, 0, 2, 0, 0, 0, 2]\ntranslation: [0, 0, 0]\n',
    'rotation: [1, 0, 0, 0, 1, 0, 0, 0, -1]\ntranslation: [0, 0, 0]\n',
    'rotation: [1, 0, 0, 0, 1, 0, 0, 0, 1]\ntranslation: [0, .nan, 0]\n',
    'rotation: [1, 0, 0, 0, 1, 0, 0, 0, one]\ntranslation: [0, 0, 0]\n',
    'rotation: 1\ntranslation: [0, 0, 0]\n',
    '[1, 2, 3]\n',
])
def test_bad_extrinsics_files_raise(tmp_path, text):
    path = write(tmp_path / 'ext.yaml', text)
    with pytest.raises(CalibrationError) as exc:
        load_extrinsics(path)
    assert str(path) in str(exc.value)


def test_projector_yaml_round_trip_and_relative_reference(tmp_path):
    folder = tmp_path / 'rig'
    path = save_projector(folder / 'projector.yaml', Projector(0.04, 0.6, 'ref/reference.png'))
    back = load_projector(path)
    assert (back.baseline_m, back.z0_m) == (0.04, 0.6)
    assert Path(back.reference) == folder / 'ref' / 'reference.png'
    # the stored path stays relative, so the folder can be moved
    assert yaml.safe_load(path.read_text())['reference'] == 'ref/reference.png'
    absolute = tmp_path / 'elsewhere' / 'r.png'
    back_abs = load_projector(save_projector(folder / 'p2.yaml',
                                             Projector(-0.05, 0.8, str(absolute))))
    assert back_abs == Projector(-0.05, 0.8, str(absolute))
    none = load_projector(save_projector(folder / 'p3.yaml', Projector(0.04, 0.6)))
    assert none.reference == ''


@pytest.mark.parametrize('text', [
    'z0: 0.6\n', 'baseline: 0.04\n', 'baseline: 0\nz0: 0.6\n', 'baseline: 0.04\nz0: -1\n',
    'baseline: .nan\nz0: 0.6\n', 'baseline: abc\nz0: 0.6\n', '- 1\n',
])
def test_bad_projector_files_raise(tmp_path, text):
    path = write(tmp_path / 'projector.yaml', text)
    with pytest.raises(CalibrationError) as exc:
        load_projector(path)
    assert str(path) in str(exc.value)


def test_rig_save_load_round_trip(tmp_path):
    rig = load_rig(default_rig_dir())
    save_rig(tmp_path / 'rig', rig)
    assert sorted(p.name for p in (tmp_path / 'rig').iterdir()) == [
        'extrinsics.yaml', 'ir.yaml', 'projector.yaml', 'rgb.yaml']
    assert load_rig(tmp_path / 'rig') == rig


# ------------------------------------------------------------------- atomic writes

def test_second_write_keeps_the_previous_file_as_bak(tmp_path):
    path = tmp_path / 'rgb.yaml'
    save_camera_model(path, model())
    old = path.read_text()
    newer = CameraModel(Intrinsics(700.0, 700.0, 320.0, 240.0, 640, 480), name='rgb')
    save_camera_model(path, newer)
    bak = tmp_path / 'rgb.yaml.bak'
    assert bak.read_text() == old
    assert load_camera_model(bak) == model()
    np.testing.assert_array_equal(load_camera_model(path).K, newer.K)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['rgb.yaml', 'rgb.yaml.bak']
    atomic_write_text(path, 'third\n')
    assert bak.read_text() == camera_model_to_yaml(newer)
    assert path.read_text() == 'third\n'


def test_write_without_backup_keeps_no_bak(tmp_path):
    path = tmp_path / 'x.txt'
    atomic_write_text(path, 'one', backup=False)
    atomic_write_text(path, 'two', backup=False)
    assert path.read_text() == 'two'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['x.txt']
    assert oct(os.stat(path).st_mode & 0o777) == oct(0o644)


@pytest.mark.parametrize('failing_call', ['every', 'final'])
def test_failed_write_leaves_the_original_intact(tmp_path, monkeypatch, failing_call):
    """A failure while replacing the file (any os.replace call, or only the last one, which
    puts the new file in place) must leave the original at ``path`` and no temp file."""
    path = tmp_path / 'ir.yaml'
    save_camera_model(path, model())
    original = path.read_text()
    real_replace = os.replace

    def failing_replace(src, dst, *args, **kwargs):
        if failing_call == 'every' or Path(src).name.endswith('.tmp'):
            raise OSError('disk full (simulated)')
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(calib_io.os, 'replace', failing_replace)
    newer = CameraModel(Intrinsics(700.0, 700.0, 320.0, 240.0, 640, 480), name='ir')
    with pytest.raises(OSError, match='simulated'):
        save_camera_model(path, newer)
    monkeypatch.undo()
    assert path.read_text() == original
    assert load_camera_model(path) == model()
    leftovers = [p.name for p in tmp_path.iterdir() if p.name not in ('ir.yaml', 'ir.yaml.bak')]
    assert leftovers == []


def test_failed_write_of_a_new_file_leaves_nothing(tmp_path, monkeypatch):
    def failing_replace(src, dst, *args, **kwargs):
        raise OSError('disk full (simulated)')

    monkeypatch.setattr(calib_io.os, 'replace', failing_replace)
    with pytest.raises(OSError):
        atomic_write_text(tmp_path / 'new.yaml', 'x: 1\n')
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------- shipped default rig

# The paper's calibration as printed (DESIGN.md, "Geometry conventions"), at sensor resolution:
# Table 2 (IR, 1280x800), Table 3 (colour, 1280x960): fu, fv, cx, cy; Table 4: R (rows; its
# fourth column, a repeat of the first, dropped); Table 5: t in mm; Tables 6 and 7: distortion
# in the paper's order (k1, k2, k3, p1, p2).
PAPER_IR = (905.832, 951.283, 646.825, 384.165)
PAPER_RGB = (905.832, 905.832, 654.887, 480.571)
PAPER_R = np.array([[0.999995, -0.00240419, 0.00213467],
                    [0.00239793, 0.999993, 0.00293193],
                    [-0.0021417, -0.0029268, 0.999993]])
PAPER_T_MM = (-9.84032, 0.00115723, -0.568239)
PAPER_IR_DIST = (0.0, 0.0, 0.0, 0.0, 0.0)
PAPER_RGB_DIST = (0.0595024, -0.0776618, 6.60556e-5, -0.000618483, 0.0)


def _half(fu: float, fv: float, cx: float, cy: float) -> tuple[float, float, float, float]:
    """Sensor to stream resolution: f' = f / 2, c' = (c + 0.5) / 2 - 0.5 (pixel centres)."""
    return fu / 2, fv / 2, (cx + 0.5) / 2 - 0.5, (cy + 0.5) / 2 - 0.5


def _fx_fy_cx_cy(cam: CameraModel) -> tuple[float, float, float, float]:
    i = cam.intrinsics
    return i.fx, i.fy, i.cx, i.cy


def test_default_rig_is_the_papers_calibration_at_stream_resolution():
    """config/rig/ is Tables 2-7 (issue 16): K and D at the stream resolutions and, scaled
    back, at the sensor's; R the printed rotation made orthonormal; t in metres."""
    rig = load_rig(default_rig_dir())
    assert isinstance(rig, Rig)
    assert (rig.ir.width, rig.ir.height) == (640, 400)
    assert (rig.rgb.width, rig.rgb.height) == (640, 480)
    # K at the streams' 640x400 / 640x480, and at the sensor's 1280x800 / 1280x960.
    assert _fx_fy_cx_cy(rig.ir) == pytest.approx(_half(*PAPER_IR), rel=0, abs=1e-9)
    assert _fx_fy_cx_cy(rig.rgb) == pytest.approx(_half(*PAPER_RGB), rel=0, abs=1e-9)
    ir_full, rgb_full = rig.ir.scaled(1280, 800), rig.rgb.scaled(1280, 960)
    assert (ir_full.width, ir_full.height, rgb_full.width, rgb_full.height) == (
        1280, 800, 1280, 960)
    assert _fx_fy_cx_cy(ir_full) == pytest.approx(PAPER_IR, rel=0, abs=1e-9)
    assert _fx_fy_cx_cy(rgb_full) == pytest.approx(PAPER_RGB, rel=0, abs=1e-9)
    for cam in (rig.ir, rig.rgb, ir_full, rgb_full):
        np.testing.assert_array_equal(cam.K[0, 1], 0.0)  # zero skew (Tables 2, 3)
        np.testing.assert_allclose(cam.P[:, :3], cam.K, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(cam.P[:, 3], 0.0)
        np.testing.assert_array_equal(cam.R, np.eye(3))
    # The print's oddities are kept as printed (and flagged in config/rig/README.md).
    assert rig.ir.intrinsics.fy / rig.ir.intrinsics.fx == pytest.approx(1.050, abs=5e-4)
    assert rig.rgb.intrinsics.fx == rig.ir.intrinsics.fx
    # D: Table 6 (IR) zero; Table 7 (colour) reordered from (k1, k2, k3, p1, p2) to OpenCV's
    # (k1, k2, p1, p2, k3); resolution-independent.
    for cam, paper in ((rig.ir, PAPER_IR_DIST), (rig.rgb, PAPER_RGB_DIST),
                       (ir_full, PAPER_IR_DIST), (rgb_full, PAPER_RGB_DIST)):
        k1, k2, k3, p1, p2 = paper
        assert cam.distortion.model is DistortionModel.PLUMB_BOB
        assert cam.distortion.coeffs == (k1, k2, p1, p2, k3)
    assert rig.rgb.distortion.coeffs == (0.0595024, -0.0776618, -0.000618483, 0.0, 6.60556e-5)
    assert rig.ir.distortion.is_zero
    # R: within 1e-5 of Table 4 (the print has 6 digits), and a rotation to 1e-12.
    r = rig.T_rgb_from_ir.R
    assert float(np.max(np.abs(r - PAPER_R))) < 1e-5
    assert float(np.max(np.abs(r @ r.T - np.eye(3)))) < 1e-12
    assert abs(float(np.linalg.det(r)) - 1.0) < 1e-12
    rig.T_rgb_from_ir.validate(tol=1e-12)
    # ... and the nearest rotation to the printed matrix (SVD), not just any nearby one.
    u, _, vt = np.linalg.svd(PAPER_R)
    np.testing.assert_allclose(r, u @ vt, rtol=0, atol=1e-15)
    # t: Table 5 (mm), stored in metres.
    t = rig.T_rgb_from_ir.translation
    assert t == pytest.approx(tuple(v / 1000.0 for v in PAPER_T_MM), rel=1e-12, abs=0)
    assert rig.T_rgb_from_ir.parent == 'camera_rgb_optical_frame'
    assert rig.T_rgb_from_ir.child == 'camera_ir_optical_frame'
    # The projector is not in the paper: nominal values (labelled so in the README).
    assert rig.projector.baseline_m == 0.04
    assert rig.projector.z0_m == 0.6
    assert math.isfinite(rig.projector.baseline_m)
    assert Path(rig.projector.reference).name == 'reference.png'


def test_default_rig_dir_is_the_source_tree_config():
    here = Path(__file__).resolve().parents[1]
    assert default_rig_dir() == here / 'config' / 'rig'
    assert (default_rig_dir() / 'README.md').is_file()
