"""`stereofas depth` (monocular and binocular) on files written from the synthetic camera."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np

from stereofas_ros.camera import default_rig_dir, load_rig
from stereofas_ros.cli import main
from stereofas_ros.sources import SyntheticCamera, SyntheticConfig

RIG = default_rig_dir()


def _frame():
    rig = load_rig(RIG)
    cam = SyntheticCamera(rig, SyntheticConfig(distance_m=0.5))
    return rig, cam, cam.render(2)


def _face(frame):
    # The face region away from its outline (a block-size band), as in test_depth.py.
    return cv2.erode(frame.face_mask.astype(np.uint8), np.ones((23, 23), np.uint8)) > 0


def _within(depth, frame):
    face = _face(frame)
    truth = frame.depth_ir_mm.astype(float)
    ok = depth[face] > 0
    return ok.mean(), np.mean(np.abs(depth[face] - truth[face]) <= 0.01 * truth[face])


def test_monocular_with_numbers_and_with_rig(tmp_path):
    rig, cam, frame = _frame()
    cv2.imwrite(str(tmp_path / 's.png'), frame.speckle)
    cv2.imwrite(str(tmp_path / 'r.png'), cam.reference_image())
    args = ['depth', '--speckle', str(tmp_path / 's.png'), '--reference', str(tmp_path / 'r.png'),
            '--fx', str(rig.ir.intrinsics.fx), '--baseline', '0.04', '--z0', '0.6',
            '--out', str(tmp_path / 'd.png'), '--disparity-out', str(tmp_path / 'd.npy')]
    assert main(args) == 0
    depth = cv2.imread(str(tmp_path / 'd.png'), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16
    valid, within = _within(depth, frame)
    assert valid > 0.98 and within > 0.98
    disp = np.load(tmp_path / 'd.npy')
    assert disp.dtype == np.float32 and np.isnan(disp[depth == 0]).all()
    face = _face(frame) & (depth > 0)
    assert np.sqrt(np.mean((disp[face] - frame.disparity[face]) ** 2)) < 0.3
    # The same from the rig folder alone (fx, baseline, z0 and the shipped reference).
    assert main(['depth', '--speckle', str(tmp_path / 's.png'), '--rig', str(RIG),
                 '--out', str(tmp_path / 'd2.png')]) == 0
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / 'd2.png'), cv2.IMREAD_UNCHANGED),
                                  depth)


def test_binocular(tmp_path):
    rng = np.random.default_rng(1)
    left = (cv2.GaussianBlur(rng.random((200, 320)).astype(np.float32), (0, 0), 1.0)
            * 255).astype(np.uint8)
    d_true = 24.0
    shift = np.float32([[1, 0, -d_true], [0, 1, 0]])
    right = cv2.warpAffine(left, shift, (320, 200), flags=cv2.INTER_CUBIC,
                           borderMode=cv2.BORDER_REFLECT)
    cv2.imwrite(str(tmp_path / 'l.png'), left)
    cv2.imwrite(str(tmp_path / 'r.png'), right)
    assert main(['depth', '--left', str(tmp_path / 'l.png'), '--right', str(tmp_path / 'r.png'),
                 '--fx', '500', '--baseline', '0.05', '--out', str(tmp_path / 'd.png'),
                 '--disparity-out', str(tmp_path / 'd.npy')]) == 0
    disp = np.load(tmp_path / 'd.npy')[20:-20, 60:-20]
    assert np.mean(np.abs(disp - d_true) < 1.0) > 0.98
    depth = cv2.imread(str(tmp_path / 'd.png'), cv2.IMREAD_UNCHANGED)[20:-20, 60:-20]
    assert abs(np.median(depth[depth > 0]) - 500 * 0.05 / d_true * 1000) < 5


def test_errors_are_clear(tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'stereofas_ros.cli', 'depth', '--speckle',
                           str(tmp_path / 'nope.png'), '--rig', str(RIG), '--out',
                           str(tmp_path / 'd.png')], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'nope.png' in proc.stderr and 'Traceback' not in proc.stderr
    assert main(['depth', '--out', str(tmp_path / 'd.png'), '--fx', '500']) == 2
    rig, cam, frame = _frame()
    cv2.imwrite(str(tmp_path / 's.png'), frame.speckle[:200])
    assert main(['depth', '--speckle', str(tmp_path / 's.png'), '--rig', str(RIG),
                 '--out', str(tmp_path / 'd.png')]) == 2
    assert not (tmp_path / 'd.png').exists()
