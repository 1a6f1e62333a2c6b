"""The driver's calibration files (ros.camera_info_files): where a stream's file is, the
calibration a stream starts with (its file, else the rig's; scaled to the stream), and what
set_camera_info accepts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stereofas_ros.camera import default_rig_dir, load_rig, save_camera_model
from stereofas_ros.errors import CalibrationError

pytest.importorskip('rclpy')

from stereofas_ros.ros.camera_info_files import (  # noqa: E402
    accepted_model,
    info_path,
    starting_model,
)
from stereofas_ros.ros.conversions import camera_info_from_model  # noqa: E402


class Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def error(self, msg: str) -> None:
        self.lines.append(('error', msg))

    def warning(self, msg: str) -> None:
        self.lines.append(('warning', msg))


@pytest.fixture
def rig():
    return load_rig(str(default_rig_dir())).at_resolution((640, 400), (640, 480))


def test_info_path_follows_camera_info_manager(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    assert info_path('', 'stereofas', 'rgb') == tmp_path / 'camera_info' / 'stereofas_rgb.yaml'
    assert info_path('file:///data/ir.yaml', 'stereofas', 'ir') == Path('/data/ir.yaml')
    assert info_path('~/ir.yaml', 'x', 'ir') == Path.home() / 'ir.yaml'


def test_starting_model_takes_the_file_scales_it_and_falls_back_to_the_rig(rig, tmp_path):
    log = Log()
    missing = tmp_path / 'none.yaml'
    assert starting_model(missing, rig.rgb, 'rgb', (640, 480), log) is rig.rgb
    assert log.lines == []
    big = save_camera_model(tmp_path / 'rgb.yaml', rig.rgb.scaled(1280, 960))
    model = starting_model(big, rig.ir, 'rgb', (640, 480), log)  # the file, not the rig
    assert (model.width, model.height) == (640, 480)
    assert model.intrinsics.fx == pytest.approx(rig.rgb.intrinsics.fx)
    assert log.lines == [('warning', 'rgb calibration is for 1280x960, the stream is 640x480:'
                                     ' scaling it')]
    bad = tmp_path / 'bad.yaml'
    bad.write_text('camera_matrix: [1, 2\n', encoding='utf-8')
    log.lines.clear()
    assert starting_model(bad, rig.ir, 'ir', (640, 400), log) is rig.ir
    assert [level for level, _ in log.lines] == ['error']
    assert log.lines[0][1].endswith('; using the rig calibration instead')


def test_accepted_model_fills_r_and_checks_the_size(rig):
    info = camera_info_from_model(rig.rgb)
    info.r = [0.0] * 9
    model = accepted_model(info, 'stereofas_rgb', 'rgb', (640, 480))
    np.testing.assert_array_equal(model.R, np.eye(3))
    with pytest.raises(CalibrationError, match='expected a rgb calibration for 1280x960, got'
                                               ' 640x480'):
        accepted_model(info, 'stereofas_rgb', 'rgb', (1280, 960))
    info.r = [2.0, 0, 0, 0, 1, 0, 0, 0, 1]
    with pytest.raises(CalibrationError, match='rotation or all zeros'):
        accepted_model(info, 'stereofas_rgb', 'rgb', (640, 480))
