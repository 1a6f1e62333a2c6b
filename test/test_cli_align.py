"""`stereofas align` on files written from the synthetic camera."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest

from stereofas_ros.align import DepthToColor
from stereofas_ros.camera import default_rig_dir, load_rig
from stereofas_ros.cli import main
from stereofas_ros.sources import SyntheticCamera, SyntheticConfig

RIG = default_rig_dir()


@pytest.fixture(scope='module')
def frame():
    return SyntheticCamera(load_rig(RIG), SyntheticConfig(distance_m=0.45)).render(3)


def _args(tmp_path, **extra):
    args = ['align', '--depth', str(tmp_path / 'depth.png'), '--ir-info', str(RIG / 'ir.yaml'),
            '--rgb-info', str(RIG / 'rgb.yaml'), '--extrinsics', str(RIG / 'extrinsics.yaml'),
            '--out', str(tmp_path / 'aligned.png')]
    for k, v in extra.items():
        args += [f'--{k.replace("_", "-")}', str(v)]
    return args


def test_align_files(tmp_path, frame):
    cv2.imwrite(str(tmp_path / 'depth.png'), frame.depth_ir_mm)
    cv2.imwrite(str(tmp_path / 'ir.png'), frame.ir)
    cv2.imwrite(str(tmp_path / 'rgb.png'), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR))
    assert main(_args(tmp_path, ir=tmp_path / 'ir.png', out_ir=tmp_path / 'air.png',
                      rgb=tmp_path / 'rgb.png', out_rgbi=tmp_path / 'rgbi.png')) == 0
    aligned = cv2.imread(str(tmp_path / 'aligned.png'), cv2.IMREAD_UNCHANGED)
    rig = load_rig(RIG)
    core = DepthToColor(rig.ir, rig.rgb, rig.T_rgb_from_ir)
    np.testing.assert_array_equal(aligned, core.align_depth(frame.depth_ir_mm))
    gt = frame.depth_rgb_mm.astype(float)
    both = (aligned > 0) & frame.face_mask_rgb
    assert both.sum() > 0.95 * frame.face_mask_rgb.sum()
    assert np.mean(np.abs(aligned[both] - gt[both]) <= 0.01 * gt[both]) > 0.99
    rgbi = cv2.imread(str(tmp_path / 'rgbi.png'), cv2.IMREAD_UNCHANGED)
    assert rgbi.shape == (480, 640, 4)
    np.testing.assert_array_equal(cv2.cvtColor(rgbi, cv2.COLOR_BGRA2RGBA)[..., :3], frame.rgb)
    air = cv2.imread(str(tmp_path / 'air.png'), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(rgbi[..., 3], air)
    face = frame.face_mask_rgb & (air > 0)
    assert np.median(np.abs(air[face].astype(int) - frame.ir_in_rgb[face])) <= 3


def test_align_errors_are_clear(tmp_path, frame):
    proc = subprocess.run([sys.executable, '-m', 'stereofas_ros.cli', *_args(tmp_path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert 'depth.png' in proc.stderr and 'Traceback' not in proc.stderr
    cv2.imwrite(str(tmp_path / 'depth.png'), frame.ir)  # 8-bit, not depth
    assert main(_args(tmp_path)) == 2
    cv2.imwrite(str(tmp_path / 'depth.png'), frame.depth_ir_mm[:200])  # wrong size
    assert main(_args(tmp_path)) == 2
    assert not (tmp_path / 'aligned.png').exists()
