"""Calibration: ``stereofas calibrate`` on rendered board images recovers the known rig; the
quality gates refuse bad data without touching good files; the report.

The data: 20 synchronised IR + RGB image pairs per board type, rendered through the default
rig's models (IR 640x400 with barrel distortion, RGB 640x480 with the paper's distortion),
T_rgb_from_ir = the rig's translation with a small extra rotation (so that R's direction is
checked too). 12 poses are seen by both cameras; 8 more aim at the RGB image's corners and
top / bottom rows, which the IR camera's narrower field cannot see (there the IR detector
reports no board, or a partial ChArUco view), so the RGB distortion is constrained over the
whole image. IR frames are dim 10-bit values in 16-bit PNGs with an uneven flood
illumination, blur and noise; RGB frames are blurred, noisy 8-bit colour.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from board_helpers import add_noise, blur, to_rgb, to_uint16, uneven_lighting

from stereofas_ros.calibration import (
    QualityGates,
    calibrate_mono,
    calibrate_stereo,
    calibrate_views,
    calibration_problems,
    render_report,
    report_size,
    write_calibration,
)
from stereofas_ros.calibration import boards as B
from stereofas_ros.camera import (
    CameraModel,
    Extrinsics,
    default_rig_dir,
    distort_normalized,
    load_camera_model,
    load_extrinsics,
    load_rig,
)
from stereofas_ros.cli import main as cli_main
from stereofas_ros.errors import CalibrationError

RIG = load_rig(default_rig_dir())
T_TRUE = Extrinsics.create(
    cv2.Rodrigues(np.radians([0.4, -0.6, 0.3]).reshape(3, 1))[0], RIG.T_rgb_from_ir.t,
    'camera_rgb_optical_frame', 'camera_ir_optical_frame')
CORNERS_AND_EDGES = [(-1, -1), (1, -1), (-1, 1), (1, 1), (0, -1), (0, 1)]

# board type -> (board, CLI arguments, distance (m), overhang of the RGB-only poses)
CASES = {
    'circles': (B.CircleGridBoard(9, 6, 0.03, ring=True),  # the paper's ring board
                ['--board', 'circles', '--ring', '--cols', '9', '--rows', '6', '--spacing',
                 '0.03'], 0.5, 0.0),
    'acircles': (B.CircleGridBoard(7, 8, 0.017, asymmetric=True),
                 ['--board', 'acircles', '--cols', '7', '--rows', '8', '--spacing', '0.017'],
                 0.5, 0.0),
    'chessboard': (B.ChessboardBoard(11, 8, 0.02),
                   ['--board', 'chessboard', '--cols', '11', '--rows', '8', '--spacing',
                    '0.02'], 0.42, 0.0),
    'charuco': (B.CharucoBoard(10, 8, 0.022, 0.015),
                ['--board', 'charuco', '--cols', '10', '--rows', '8', '--spacing', '0.022',
                 '--marker-size', '0.015'], 0.4, 0.3),
}


def ir_frame(img: np.ndarray, i: int) -> np.ndarray:
    return to_uint16(add_noise(uneven_lighting(blur(img, 0.9), 0.6), 0.006, 2 * i),
                       1023)


def rgb_frame(img: np.ndarray, i: int) -> np.ndarray:
    return to_rgb(add_noise(blur(img, 0.8), 0.01, 2 * i + 1))


def rig_poses(board, distance: float, overhang: float, seed: int = 0) -> list[Extrinsics]:
    """T_ir_from_board: 12 poses both cameras see, 8 aimed at the RGB image's borders."""
    shared = B.board_pose_sequence(12, distance, seed, board=board, camera=RIG.ir,
                                   others=[(RIG.rgb, T_TRUE)], max_tilt_deg=40)
    rgb_only = B.board_pose_sequence(8, distance, seed + 100, board=board, camera=RIG.rgb,
                                     max_tilt_deg=40, overhang=overhang,
                                     regions=CORNERS_AND_EDGES)
    T_ir_from_rgb = T_TRUE.inverse()
    return shared + [T_ir_from_rgb.compose(T) for T in rgb_only]


def write_pairs(folder: Path, board, poses: list[Extrinsics]) -> None:
    (folder / 'ir').mkdir(parents=True)
    (folder / 'rgb').mkdir(parents=True)
    for i, T in enumerate(poses):
        ir = ir_frame(B.render_board(board, RIG.ir, T), i)
        rgb = rgb_frame(B.render_board(board, RIG.rgb, T_TRUE.compose(T)), i)
        assert cv2.imwrite(str(folder / 'ir' / f'view_{i:02d}.png'), ir)
        assert cv2.imwrite(str(folder / 'rgb' / f'view_{i:02d}.png'),
                           cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


@pytest.fixture(scope='module')
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp('boards')
    for kind, (board, _, distance, overhang) in CASES.items():
        write_pairs(root / kind, board, rig_poses(board, distance, overhang))
    return root


def run_cli(args: list[str], capsys) -> tuple[int, str, str]:
    code = cli_main(['calibrate', *args])
    out = capsys.readouterr()
    return code, out.out, out.err


def model_difference_px(true: CameraModel, est: CameraModel) -> float:
    """Max over the whole image of |pixel - est.project(true ray of that pixel)|."""
    u, v = np.meshgrid(np.linspace(0, true.width - 1, 65), np.linspace(0, true.height - 1, 49))
    px = np.stack([u, v], axis=-1)
    xy = true.undistort_pixels(px)
    back = est.normalized_to_pixels(distort_normalized(xy, est.distortion))
    return float(np.linalg.norm(back - px, axis=-1).max())


def assert_recovers(true: CameraModel, est: CameraModel) -> None:
    ti, ei = true.intrinsics, est.intrinsics
    assert (est.width, est.height) == (true.width, true.height)
    assert abs(ei.fx / ti.fx - 1) < 0.005 and abs(ei.fy / ti.fy - 1) < 0.005, (ei, ti)
    assert math.hypot(ei.cx - ti.cx, ei.cy - ti.cy) < 1.0, (ei, ti)
    diff = model_difference_px(true, est)
    assert diff < 0.5, f'{est.name}: the models differ by {diff:.3f} px over the image'


def assert_extrinsics(est: Extrinsics) -> None:
    assert (est.parent, est.child) == ('camera_rgb_optical_frame', 'camera_ir_optical_frame')
    dR = Extrinsics.create(est.R @ T_TRUE.R.T, [0, 0, 0]).rotation_angle_deg()
    dt = float(np.linalg.norm(est.t - T_TRUE.t))
    assert dR < 0.1 and dt < 0.001, (dR, dt * 1000)


# --------------------------------------------------------------------------- the CLI

@pytest.mark.parametrize('kind', list(CASES))
def test_cli_recovers_the_rig(kind, datasets, tmp_path, capsys):
    board, board_args, _, _ = CASES[kind]
    data = datasets / kind
    out = tmp_path / 'calib'
    code, stdout, stderr = run_cli(
        ['--images', str(data / 'ir' / '*.png'), '--second-images', str(data / 'rgb' / '*.png'),
         *board_args, '--out-dir', str(out)], capsys)
    assert code == 0, stdout + stderr
    ir = load_camera_model(out / 'ir.yaml')
    rgb = load_camera_model(out / 'rgb.yaml')
    assert (ir.name, rgb.name) == ('ir', 'rgb')
    assert_recovers(RIG.ir, ir)
    assert_recovers(RIG.rgb, rgb)
    assert_extrinsics(load_extrinsics(out / 'extrinsics.yaml'))
    summary = yaml.safe_load((out / 'summary.yaml').read_text())
    assert set(summary) == {'ir', 'rgb', 'stereo'}
    assert summary['rgb']['views'] == 20 and summary['ir']['views'] >= 12
    for key in ('ir', 'rgb', 'stereo'):
        assert 0 < summary[key]['rms'] < 0.1
    assert summary['stereo']['pairs'] >= 12
    report = cv2.imread(str(out / 'report.png'))
    assert report is not None and report.shape[1::-1] == report_size(2)
    # the files are readable as a rig folder (with a projector file from elsewhere)
    shutil.copy(default_rig_dir() / 'projector.yaml', out / 'projector.yaml')
    assert load_rig(out).T_rgb_from_ir.parent == 'camera_rgb_optical_frame'
    assert 'stereo T_rgb_from_ir' in stdout


def test_cli_mono_and_names(datasets, tmp_path, capsys):
    data = datasets / 'circles'
    out = tmp_path / 'mono'
    code, stdout, stderr = run_cli(
        ['--images', str(data / 'rgb' / '*.png'), *CASES['circles'][1], '--out-dir', str(out),
         '--names', 'colour'], capsys)
    assert code == 0, stdout + stderr
    assert sorted(p.name for p in out.iterdir()) == ['colour.yaml', 'report.png',
                                                     'summary.yaml']
    assert_recovers(RIG.rgb, load_camera_model(out / 'colour.yaml'))
    assert cv2.imread(str(out / 'report.png')).shape[1::-1] == report_size(1)


def test_cli_joint_refinement(datasets, tmp_path, capsys):
    data = datasets / 'chessboard'
    out = tmp_path / 'refined'
    code, stdout, stderr = run_cli(
        ['--images', str(data / 'ir' / '*.png'), '--second-images', str(data / 'rgb' / '*.png'),
         *CASES['chessboard'][1], '--out-dir', str(out), '--names', 'ir,rgb',
         '--refine-stereo'], capsys)
    assert code == 0, stdout + stderr
    assert_recovers(RIG.ir, load_camera_model(out / 'ir.yaml'))
    assert_recovers(RIG.rgb, load_camera_model(out / 'rgb.yaml'))
    assert_extrinsics(load_extrinsics(out / 'extrinsics.yaml'))
    assert yaml.safe_load((out / 'summary.yaml').read_text())['stereo']['refined'] is True


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_gates_keep_a_good_calibration(datasets, tmp_path, capsys):
    """A good calibration, then 3 views: refused, every byte unchanged; --force writes and
    keeps the good files as .bak."""
    data = datasets / 'circles'
    out = tmp_path / 'calib'
    args = [*CASES['circles'][1], '--out-dir', str(out)]
    code, stdout, stderr = run_cli(['--images', str(data / 'ir' / '*.png'), '--second-images',
                                    str(data / 'rgb' / '*.png'), *args], capsys)
    assert code == 0, stdout + stderr
    good = _snapshot(out)
    few = tmp_path / 'few'
    for cam in ('ir', 'rgb'):
        (few / cam).mkdir(parents=True)
        for i in range(3):  # three poses both cameras see
            shutil.copy(data / cam / f'view_{i:02d}.png', few / cam)
    few_args = ['--images', str(few / 'ir' / '*.png'), '--second-images',
                str(few / 'rgb' / '*.png'), *args]
    code, stdout, stderr = run_cli(few_args, capsys)
    assert code == 2
    assert 'too few views: 3 kept' in stderr and 'nothing was written' in stderr
    assert _snapshot(out) == good  # same files, same bytes, no .bak
    code, stdout, stderr = run_cli([*few_args, '--force'], capsys)
    assert code == 0, stdout + stderr
    now = _snapshot(out)
    for name in ('ir.yaml', 'rgb.yaml', 'extrinsics.yaml', 'summary.yaml', 'report.png'):
        assert now[name + '.bak'] == good[name], name
        assert now[name] != good[name], name
    forced = yaml.safe_load(now['summary.yaml'])['ir']
    assert forced['views'] == 3 and forced['passed_gates'] is False
    # the forced, failing calibration is no standard: a good one replaces it again
    code, stdout, stderr = run_cli(['--images', str(data / 'ir' / '*.png'), '--second-images',
                                    str(data / 'rgb' / '*.png'), *args], capsys)
    assert code == 0, stdout + stderr
    assert _snapshot(out)['ir.yaml'] == good['ir.yaml']


def test_cli_errors(datasets, tmp_path, capsys):
    out = tmp_path / 'calib'
    code, _, stderr = run_cli(['--images', str(tmp_path / 'nothing' / '*.png'),
                               *CASES['circles'][1], '--out-dir', str(out)], capsys)
    assert code == 2 and 'expected images matching --images' in stderr
    # circle grid images searched for a chessboard: not found in enough views
    code, stdout, stderr = run_cli(['--images', str(datasets / 'acircles' / 'rgb' / '*.png'),
                                    *CASES['chessboard'][1], '--out-dir', str(out)], capsys)
    assert code == 2 and 'board found in 0 of 20 images' in stderr
    assert 'board not found' in stdout
    data = datasets / 'chessboard'
    code, _, stderr = run_cli(['--images', str(data / 'ir' / '*.png'), '--second-images',
                               str(data / 'rgb' / 'view_0*.png'), *CASES['chessboard'][1],
                               '--out-dir', str(out)], capsys)
    assert code == 2 and 'as many --second-images as --images' in stderr
    assert not out.exists()


# ----------------------------------------------------------------------- core: gates

def _detections(board, camera, poses, frame=rgb_frame):
    return [board.detect(frame(B.render_board(board, camera, T), i))
            for i, T in enumerate(poses)]


RING = CASES['circles'][0]


def test_no_views_says_so():
    """calibration/calibrate before any capture: '0 views' and the min_views needed, not a
    complaint about image sizes ('expected one image size over all views, got []')."""
    for gates, need in ((QualityGates(), 10), (QualityGates(min_views=12), 12)):
        with pytest.raises(CalibrationError) as info:
            calibrate_views([], [], gates=gates)
        assert str(info.value) == (f'ir: expected at least {need} views (min_views; 3 to'
                                   ' calibrate at all), got 0 views')
    with pytest.raises(CalibrationError, match=r'^cam: expected .* got 0 views$'):
        calibrate_mono([], (640, 480), name='cam')


def test_fronto_parallel_views_are_refused(tmp_path):
    poses = []
    for k, (x, y) in enumerate([(-0.2, -0.14), (-0.1, -0.12), (-0.02, -0.13), (-0.21, -0.06),
                                (-0.12, -0.08), (-0.03, -0.04), (-0.2, -0.02), (-0.1, -0.01),
                                (-0.03, 0.0), (-0.12, -0.05), (-0.16, -0.1), (-0.06, -0.07)]):
        roll = np.radians(-10 + 2 * k)
        R = cv2.Rodrigues(np.array([[0.0], [0.0], [roll]]))[0]
        poses.append(Extrinsics.create(R, [x, y, 0.45 + 0.01 * (k % 4)]))
    dets = _detections(RING, RIG.rgb, poses)
    assert all(d.ok for d in dets)
    try:
        result = calibrate_mono(dets, name='rgb')
    except CalibrationError as exc:  # the solver may not even converge
        assert 'fronto-parallel' in str(exc)
        return
    assert not result.passed_gates
    assert any('fronto-parallel' in r for r in result.reasons), result.reasons
    with pytest.raises(CalibrationError, match='fronto-parallel'):
        write_calibration(tmp_path / 'out', calibrate_views(dets, names=('rgb', 'x')))
    assert not (tmp_path / 'out').exists()


def test_parallel_tilted_views_are_refused():
    """All boards tilted the same way: tilted, yet degenerate."""
    R = cv2.Rodrigues(np.radians([25.0, 15.0, 0.0]).reshape(3, 1))[0]
    poses = []
    for k in range(12):
        x, y = -0.16 + 0.05 * (k % 4), -0.14 + 0.05 * (k // 4)
        poses.append(Extrinsics.create(R, [x, y, 0.5 + 0.02 * (k % 3)]))
    dets = _detections(RING, RIG.rgb, poses)
    assert sum(d.ok for d in dets) >= 10
    try:
        result = calibrate_mono(dets, name='rgb')
    except CalibrationError as exc:
        pytest.fail(f'expected a result with failed gates, got {exc}')
    assert not result.passed_gates
    assert any('normals within' in r or 'poorly constrained' in r for r in result.reasons), (
        result.reasons)


@pytest.fixture(scope='module')
def ring_detections():
    poses = rig_poses(RING, 0.5, 0.0)
    ir = _detections(RING, RIG.ir, poses, ir_frame)
    rgb = _detections(RING, RIG.rgb, [T_TRUE.compose(p) for p in poses])
    return ir, rgb


def test_outlier_view_is_rejected(ring_detections):
    _, rgb = ring_detections
    bad = 5
    d = rgb[bad]
    rng = np.random.default_rng(0)
    noisy = (d.points + rng.normal(0, 2.0, d.points.shape)).astype(np.float32)
    dets = list(rgb)
    dets[bad] = B.Detection(True, noisy, d.object_points, d.ids, '', d.image_size)
    result = calibrate_mono(dets, name='rgb')
    assert result.rejected == (bad,)
    assert bad not in result.kept and len(result.kept) == 19
    assert result.per_view_errors[bad] > 1.0 and result.rms < 0.05
    assert result.passed_gates, result.reasons
    assert_recovers(RIG.rgb, result.camera)


def test_coverage_gate():
    # varied tilts, but the board always in the middle of the image
    x0, y0, x1, y1 = RING.pattern_extent()
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    poses = [Extrinsics.create(p.R, np.array([0.0, 0.0, 0.6]) - p.R @ centre)
             for p in B.board_pose_sequence(12, 0.6, 4, board=RING, max_tilt_deg=35)]
    result = calibrate_mono(_detections(RING, RIG.rgb, poses), name='rgb')
    assert result.coverage < 0.5
    assert any('poor coverage' in r for r in result.reasons), result.reasons


def test_worse_calibration_is_refused(ring_detections, tmp_path):
    ir, rgb = ring_detections
    good = calibrate_views(ir, rgb)
    assert good.passed_gates, good.reasons
    out = tmp_path / 'calib'
    written = write_calibration(out, good)
    assert set(written) == {'ir', 'rgb', 'extrinsics', 'summary', 'report'}
    before = _snapshot(out)
    rng = np.random.default_rng(1)
    noisy = [B.Detection(True, (d.points + rng.normal(0, 0.1, d.points.shape)).astype(
        np.float32), d.object_points, d.ids, '', d.image_size) if d.ok else d for d in rgb]
    worse = calibrate_views(ir, noisy)
    assert worse.passed_gates and worse.mono['rgb'].rms > 1.2 * good.mono['rgb'].rms
    assert calibration_problems(out, good) == []
    assert any('is worse than' in p for p in calibration_problems(out, worse))
    with pytest.raises(CalibrationError, match='rgb: RMS .* is worse than'):
        write_calibration(out, worse)
    assert _snapshot(out) == before
    write_calibration(out, worse, force=True)
    assert (out / 'rgb.yaml.bak').read_bytes() == before['rgb.yaml']


def test_stereo_direction_and_pairs(ring_detections):
    ir, rgb = ring_detections
    m_ir = calibrate_mono(ir, name='ir')
    m_rgb = calibrate_mono(rgb, name='rgb')
    st = calibrate_stereo(m_ir, m_rgb, list(zip(ir, rgb, strict=True)))
    assert_extrinsics(st.T_second_from_first)
    both = [i for i, (a, b) in enumerate(zip(ir, rgb, strict=True)) if a.ok and b.ok]
    assert st.pairs == tuple(both) and len(both) >= 12
    # the other direction is the inverse transform, with swapped frames
    back = calibrate_stereo(m_rgb, m_ir, list(zip(rgb, ir, strict=True)))
    assert (back.T_second_from_first.parent, back.T_second_from_first.child) == (
        'camera_ir_optical_frame', 'camera_rgb_optical_frame')
    np.testing.assert_allclose(back.T_second_from_first.inverse().t, st.T_second_from_first.t,
                               atol=2e-4)
    few = QualityGates(min_pairs=50)
    pairs = list(zip(ir, rgb, strict=True))
    assert not calibrate_stereo(m_ir, m_rgb, pairs, gates=few).passed_gates


def test_report_panels(ring_detections, tmp_path):
    ir, rgb = ring_detections
    results = calibrate_views(ir, rgb)
    img = render_report(results)
    w, h = report_size(2)
    assert img.shape == (h, w, 3) and img.dtype == np.uint8
    kept = np.array([80, 160, 40], np.uint8)  # BGR of kept views' bars
    header = 48
    for row in range(2):
        y0 = header + row * 400
        bars = img[y0:y0 + 400, :640]
        cover = img[y0:y0 + 400, 640:]
        n_bar = np.count_nonzero(np.all(bars == kept, axis=2))
        assert n_bar > 500, (row, n_bar)
        # the coverage panel: covered cells in light green and coloured points
        assert np.count_nonzero(np.all(cover == [215, 240, 215], axis=2)) > 5000
        sat = cv2.cvtColor(cover, cv2.COLOR_BGR2HSV)[..., 1]
        assert np.count_nonzero(sat > 150) > 200
    # a rejected view shows in red
    noise = np.random.default_rng(2).normal(0, 2.0, rgb[19].points.shape)
    mono = calibrate_mono([*rgb[:19], B.Detection(
        True, (rgb[19].points + noise).astype(np.float32), rgb[19].object_points, rgb[19].ids,
        '', rgb[19].image_size)], name='rgb')
    assert mono.rejected == (19,)
    red = render_report([mono])
    assert red.shape[1::-1] == report_size(1)
    assert np.count_nonzero(np.all(red[48:448, :640] == [40, 40, 220], axis=2)) > 50
