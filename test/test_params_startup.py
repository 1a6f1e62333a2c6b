"""Parameters as ROS users type them: an integer where a double is declared is accepted at
start-up (``-p fps:=30``) and live (``ros2 param set fps 25``); a bad value at start-up (out of
range, not one of the choices, a type that cannot be converted) is one FATAL line and exit code
2 in every node executable, never a traceback."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import wait_until
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from stereofas_ros.errors import ConfigError
from stereofas_ros.nodes.calibration_service import CalibrationService
from stereofas_ros.nodes.camera_driver import CameraDriver
from stereofas_ros.nodes.d2c_aligner import D2CAligner
from stereofas_ros.nodes.session_recorder import SessionRecorder
from stereofas_ros.nodes.speckle_depth import SpeckleDepthNode
from stereofas_ros.ros.params import Param


def run_executable(name: str, *params: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    cmd = [sys.executable, '-m', f'stereofas_ros.nodes.{name}', '--ros-args']
    for p in params:
        cmd += ['-p', p]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ))


# --------------------------------------------------------------------------- the specs

def test_an_integer_for_a_double_is_converted_and_other_types_are_refused():
    fps = Param('fps', 30.0, 'rate', range=(0.1, 120.0))
    assert fps.coerce(30) == 30.0 and isinstance(fps.coerce(30), float)
    assert fps.coerce(12.5) == 12.5
    with pytest.raises(ConfigError, match=r"fps: expected a double, got 'abc' \(a string\)"):
        fps.coerce('abc')
    with pytest.raises(ConfigError, match=r'fps: expected a double, got True \(a boolean\)'):
        fps.coerce(True)
    with pytest.raises(ConfigError, match=r'fps: expected a value in \[0.1, 120.0\], got 500'):
        fps.coerce(500)
    width = Param('rgb.width', 640, 'px', range=(16, 8192))
    with pytest.raises(ConfigError, match=r'rgb.width: expected an integer, got 640.5'):
        width.coerce(640.5)  # a double is not silently truncated
    gains = Param('gains', [1.0, 2.0], 'a list of doubles')
    assert gains.coerce([1, 3]) == [1.0, 3.0]
    names = Param('topics', ['auto'], 'a list of strings')
    with pytest.raises(ConfigError, match='expected a list of strings'):
        names.coerce([1, 2])


# ------------------------------------------------------------------- in process, every node

NODES = {
    'camera_driver': (CameraDriver, 'fps', 30, 15.0),
    'speckle_depth': (SpeckleDepthNode, 'doffs', 3, 2.0),
    'd2c_aligner': (D2CAligner, 'sync.slop', 0, 0.0),
    'calibration_service': (CalibrationService, 'timeout_s', 7, 6.0),
    'session_recorder': (SessionRecorder, 'distance_m', 1, 0.5),
}


@pytest.mark.parametrize('name', sorted(NODES))
def test_every_node_accepts_an_integer_for_a_double_at_start_up(name, ros_context, tmp_path):
    cls, param, given, _ = NODES[name]
    overrides = [Parameter(param, value=given)]
    if name == 'session_recorder':
        overrides.append(Parameter('output_dir', value=str(tmp_path)))
    node = cls(context=ros_context, parameter_overrides=overrides)
    try:
        value = node.get_parameter(param)
        assert value.type_ == Parameter.Type.DOUBLE and value.value == float(given)
        assert node.p[param] == float(given) and isinstance(node.p[param], float)
        # the descriptor is still the declared one (type, range): nothing became dynamic
        desc = node.describe_parameter(param)
        assert desc.type == Parameter.Type.DOUBLE.value and not desc.dynamic_typing
    finally:
        close = getattr(node, 'close', None)
        if close is not None:
            close()
        node.destroy_node()


@pytest.mark.parametrize('name', ['camera_driver', 'speckle_depth', 'calibration_service'])
def test_a_live_integer_for_a_double_is_accepted(name, ros_context, tmp_path):
    cls, param, _, live = NODES[name]
    node = cls(context=ros_context)
    try:
        res = node.set_parameters([Parameter(param, value=int(live))])[0]
        assert res.successful, res.reason
        assert node.get_parameter(param).value == float(int(live))
        assert isinstance(node.p[param], float)
    finally:
        close = getattr(node, 'close', None)
        if close is not None:
            close()
        node.destroy_node()


def test_ros2_param_set_with_an_integer_over_the_parameter_service(ros_context, spinner,
                                                                    tmp_path):
    """What ``ros2 param set /camera/camera_driver fps 25`` sends: an INTEGER value."""
    driver = spinner.add(CameraDriver(context=ros_context, parameter_overrides=[
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'ir.yaml'))]))
    probe = spinner.add(Node('param_probe', context=ros_context))
    client = AsyncParameterClient(probe, '/camera/camera_driver')
    assert client.wait_for_services(timeout_sec=10.0)
    future = client.set_parameters([Parameter('fps', value=25)])
    assert wait_until(future.done, timeout=10.0)
    (result,) = future.result().results
    assert result.successful, result.reason
    assert driver.p['fps'] == 25.0
    assert driver.timer.timer_period_ns == 40_000_000  # the new rate is in force
    future = client.set_parameters([Parameter('fps', value=500)])  # out of range: refused
    assert wait_until(future.done, timeout=10.0)
    (result,) = future.result().results
    assert not result.successful and 'fps' in result.reason
    assert driver.p['fps'] == 25.0


def test_a_bad_start_up_value_raises_config_error_in_process(ros_context):
    with pytest.raises(ConfigError, match=r'fps: expected a value in \[0.1, 120.0\]'):
        CameraDriver(context=ros_context, parameter_overrides=[Parameter('fps', value=500.0)])
    with pytest.raises(ConfigError, match='synthetic.material: expected one of'):
        CameraDriver(context=ros_context, parameter_overrides=[
            Parameter('synthetic.material', value='wood')])


# ------------------------------------------------------------------- every executable

BAD = {  # node: [(parameter, what the user typed, what the line names)]
    'camera_driver': [('fps', '500.0', '[0.1, 120.0]'),
                      ('synthetic.material', 'wood', "expected one of ['live'"),
                      ('fps', 'abc', "expected a double, got 'abc'")],
    'speckle_depth': [('z0_m', '20.0', '[0.0, 10.0]'),
                      ('mode', 'trinocular', "expected one of ['monocular', 'binocular']"),
                      ('opencv_threads', 'many', "expected an integer, got 'many'")],
    'd2c_aligner': [('sync.queue_size', '1000', '[1, 100]'),
                    ('qos.reliability', 'sometimes', "expected one of ['reliable'"),
                    ('sync.slop', 'fast', "expected a double, got 'fast'")],
    'calibration_service': [('max_rms_px', '50.0', '[0.01, 10.0]'),
                            ('board', 'dartboard', "expected one of ['circles'"),
                            ('board_ring', 'yes please', 'expected a boolean')],
    'session_recorder': [('distance_m', '20.0', '[0.0, 10.0]'),
                         ('qos.reliability', 'sometimes', "expected one of ['reliable'"),
                         ('autostart', 'maybe', 'expected a boolean')],
    'bag_replay': [('rate', '5000.0', '[0.001, 1000.0]'),
                   ('qos.reliability', 'sometimes', "expected one of ['reliable'"),
                   ('loop', 'often', 'expected a boolean')],
}
CASES = [(node, *case) for node, cases in BAD.items() for case in cases]


@pytest.mark.parametrize('node, param, typed, says', CASES,
                         ids=[f'{c[0]}-{c[1]}={c[2]}' for c in CASES])
def test_a_bad_start_up_value_is_one_line_and_exit_code_2(node, param, typed, says, tmp_path):
    extra = ('bag:=' + str(tmp_path / 'no_bag'),) if node == 'bag_replay' else ()
    proc = run_executable(node, *extra, f'{param}:={typed}')
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert 'Traceback' not in out, out
    lines = [x for x in out.splitlines() if x.strip()]
    assert len(lines) == 1, out
    assert lines[0].startswith('[FATAL]') and f'{param}: ' in lines[0] and says in lines[0], out


def test_the_issue_command_line_starts_the_driver(tmp_path):
    """``ros2 run stereofas_ros camera_driver --ros-args -p fps:=30``: runs (at 30 Hz)."""
    cmd = [sys.executable, '-m', 'stereofas_ros.nodes.camera_driver', '--ros-args',
           '-p', 'fps:=30', '-p', f'rgb.camera_info_url:={tmp_path / "rgb.yaml"}',
           '-p', f'ir.camera_info_url:={tmp_path / "ir.yaml"}']
    log = tmp_path / 'driver.log'
    with log.open('wb') as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=dict(os.environ))
    try:
        assert wait_until(lambda: 'at 30 Hz' in log.read_text() or proc.poll() is not None,
                          timeout=60.0), log.read_text()
        assert proc.poll() is None, log.read_text()
    finally:
        proc.send_signal(2)
        rc = proc.wait(timeout=20)
    assert rc == 0 and 'Traceback' not in log.read_text(), log.read_text()


def test_bag_replay_accepts_an_integer_for_a_double(tmp_path):
    """The start-up error is the missing bag, not the integer rate."""
    proc = run_executable('bag_replay', f'bag:={tmp_path / "no_bag"}', 'rate:=2',
                          'start_offset:=0')
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2 and 'Traceback' not in out, out
    assert str(tmp_path / 'no_bag') in out and 'rate' not in out, out
