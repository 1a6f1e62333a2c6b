"""Calibration input (issue 12): every image is first searched for the board; images without
one (any size, or not an image at all) are skipped and named in the output and in
summary.yaml; mixed sizes among the images *with* a board are refused naming the files of
each size; over ROS a capture whose size differs from the earlier views is refused with the
reason and the node keeps working.

The data: a 6x6 grid of dark discs (the issue's real photo set) rendered through a 320x240
camera with barrel distortion, and a second 400x300 camera for the mixed sizes.
"""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest
import yaml
from board_helpers import add_noise, blur, to_uint8
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from stereofas_ros.calibration import boards as B
from stereofas_ros.camera import CameraModel, Distortion, DistortionModel, Intrinsics
from stereofas_ros.cli import main as cli_main
from stereofas_ros.nodes.calibration_service import CalibrationService
from stereofas_ros.ros.conversions import numpy_to_image

BOARD = B.CircleGridBoard(6, 6, 0.025)
ARGS = ['--board', 'circles', '--cols', '6', '--rows', '6', '--spacing', '0.025']


def small_camera(w: int = 320, h: int = 240, f: float = 300.0) -> CameraModel:
    intr = Intrinsics(f, f, (w - 1) / 2 + 2.0, (h - 1) / 2 - 1.5, w, h)
    return CameraModel(intr, Distortion(DistortionModel.PLUMB_BOB, (-0.15, 0.08, 0, 0, 0)),
                       name='cam')


def board_images(cam: CameraModel, n: int, seed: int = 0) -> list[np.ndarray]:
    poses = B.board_pose_sequence(n, 0.3, seed, board=BOARD, camera=cam, max_tilt_deg=40)
    return [to_uint8(add_noise(blur(B.render_board(BOARD, cam, T), 0.8), 0.01, i))
            for i, T in enumerate(poses)]


def write(folder, images, prefix='view') -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for i, img in enumerate(images):
        name = f'{prefix}_{i:02d}.png'
        assert cv2.imwrite(str(folder / name), img)
        names.append(name)
    return names


def stray_picture(w: int, h: int, seed: int) -> np.ndarray:
    """A picture with no board: smooth blobs and stripes."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 6)
    u = np.arange(w, dtype=np.float32)[None, :]
    img = 0.5 + 4.0 * (noise - noise.mean()) + 0.2 * np.sin(u / 9.0)
    return cv2.cvtColor(to_uint8(img), cv2.COLOR_GRAY2BGR)


@pytest.fixture(scope='module')
def views():
    return board_images(small_camera(), 10)


def test_stray_images_are_skipped_and_named(views, tmp_path, capsys):
    data = tmp_path / 'photos'
    write(data, views, 'left')
    # an unrelated picture of another size, one of the same size and a file that is no image
    assert cv2.imwrite(str(data / 'left_holiday.jpg'), stray_picture(612, 459, 1))
    assert cv2.imwrite(str(data / 'left_wall.png'), stray_picture(320, 240, 2))
    (data / 'left_notes.png').write_text('not an image')
    out = tmp_path / 'calib'
    code = cli_main(['calibrate', '--images', str(data / 'left*'), *ARGS, '--out-dir', str(out),
                     '--names', 'cam', '--min-views', '8'])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert 'board found in 10 of 13 images' in printed.out
    for name in ('left_holiday.jpg', 'left_wall.png', 'left_notes.png'):
        assert f'skipped {name}' in printed.out
    assert 'skipped (no board): left_holiday.jpg, left_notes.png, left_wall.png' in printed.out
    summary = yaml.safe_load((out / 'summary.yaml').read_text())
    skipped = summary['cam']['skipped']
    assert set(skipped) == {'left_holiday.jpg', 'left_wall.png', 'left_notes.png'}
    assert 'board not found' in skipped['left_holiday.jpg']
    assert 'not an image' in skipped['left_notes.png']
    assert (summary['cam']['width'], summary['cam']['height']) == (320, 240)
    fx = yaml.safe_load((out / 'cam.yaml').read_text())['camera_matrix']['data'][0]
    assert abs(fx / 300.0 - 1) < 0.01, fx


def test_mixed_sizes_with_boards_are_refused_naming_the_files(views, tmp_path, capsys):
    data = tmp_path / 'photos'
    write(data, views[:6], 'a')
    other = write(data, board_images(small_camera(400, 300, 375.0), 3, seed=4), 'b')
    out = tmp_path / 'calib'
    code = cli_main(['calibrate', '--images', str(data / '*.png'), *ARGS, '--out-dir', str(out),
                     '--names', 'cam', '--min-views', '3'])
    err = capsys.readouterr().err
    assert code == 2
    assert 'expected one image size over the images with a board, got 2 sizes' in err
    assert '320x240: ' + ', '.join(f'a_{i:02d}.png' for i in range(6)) in err
    assert '400x300: ' + ', '.join(other) in err
    assert not out.exists()


def test_cli_model_override_and_std_devs_in_summary(views, tmp_path, capsys):
    data = tmp_path / 'photos'
    write(data, views)
    out = tmp_path / 'calib'
    code = cli_main(['calibrate', '--images', str(data / '*.png'), *ARGS, '--out-dir', str(out),
                     '--names', 'cam', '--min-views', '8', '--model', 'k1k2p'])
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert 'model k1k2p forced' in printed.out and '  std fx ' in printed.out
    summary = yaml.safe_load((out / 'summary.yaml').read_text())['cam']
    assert summary['model']['chosen'] == 'k1k2p' and summary['model']['forced'] is True
    assert set(summary['model']['held_out_px']) == {'k1k2p'}
    assert set(summary['std']) == {'fx', 'fy', 'cx', 'cy', 'k1', 'k2', 'p1', 'p2'}
    assert all(v > 0 for v in summary['std'].values())
    assert summary['uncertainty_warning_fraction'] == 0.5
    d = yaml.safe_load((out / 'cam.yaml').read_text())['distortion_coefficients']['data']
    assert len(d) == 5 and d[4] == 0.0 and d[2] != 0.0
    with pytest.raises(SystemExit):
        cli_main(['calibrate', '--images', str(data / '*.png'), *ARGS, '--out-dir', str(out),
                  '--model', 'fisheye'])
    assert "invalid choice: 'fisheye'" in capsys.readouterr().err


# ----------------------------------------------------------------------------- over ROS

def test_capture_of_another_size_is_refused(ros_context, views, tmp_path):
    calib = CalibrationService(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 'calib')),
        Parameter('board', value='circles'), Parameter('board_cols', value=6),
        Parameter('board_rows', value=6), Parameter('board_spacing_m', value=0.025),
        Parameter('board_ring', value=False), Parameter('timeout_s', value=5.0)])
    big = board_images(small_camera(400, 300, 375.0), 1, seed=4)[0]
    stamp = [1_000_000_000]

    def capture(ir: np.ndarray, rgb: np.ndarray) -> Trigger.Response:
        """calibration/capture with the pair (ir, rgb) delivered while it waits."""
        resp: list = []
        t = threading.Thread(target=lambda: resp.append(
            calib._on_capture(Trigger.Request(), Trigger.Response())))
        t.start()
        for _ in range(500):
            if calib._pair_waiters:
                break
            threading.Event().wait(0.01)
        stamp[0] += 33_000_000
        calib._on_image('ir', numpy_to_image(ir, 'mono8', stamp=stamp[0]))
        calib._on_image('rgb', numpy_to_image(cv2.cvtColor(rgb, cv2.COLOR_GRAY2RGB), 'rgb8',
                                              stamp=stamp[0]))
        t.join(10.0)
        return resp[0]

    try:
        r = capture(views[0], views[0])
        assert r.success and r.message.startswith('1 views kept'), r.message
        r = capture(big, views[1])
        assert not r.success
        assert r.message == ('capture refused: expected the size of the earlier views, got ir'
                             ' 400x300, the earlier views 320x240 (calibration/reset to start'
                             ' over at the new size); 1 views kept')
        r = capture(views[2], views[2])  # the node keeps working
        assert r.success and r.message.startswith('2 views kept'), r.message
        assert calib._on_reset(Trigger.Request(), Trigger.Response()).success
        r = capture(big, big)  # after a reset the new size is the size
        assert r.success and r.message.startswith('1 views kept'), r.message
        assert calib.sizes == {'ir': (400, 300), 'rgb': (400, 300)}
    finally:
        calib.destroy_node()
