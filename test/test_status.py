"""``stereofas status``: the table of /diagnostics (rows from statuses, STALE rows), and the
command against a running driver over DDS (one row per stream; exit 1 without nodes)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import wait_until
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from diagnostics_helpers import DiagCollector
from rclpy.parameter import Parameter

from stereofas_ros.cli import build_parser
from stereofas_ros.cli.status import StatusTable, format_table, row
from stereofas_ros.nodes.camera_driver import CameraDriver

REPO = Path(__file__).resolve().parents[1]
TIMEOUT = 120  # s: a guard against hangs


def status(name: str, level: int, message: str = 'OK', **values: str) -> DiagnosticStatus:
    return DiagnosticStatus(level=bytes([level]), name=name, message=message,
                            hardware_id='/camera',
                            values=[KeyValue(key=k, value=v) for k, v in values.items()])


@pytest.mark.parametrize(('level', 'age', 'word'), [(0, 0.5, 'OK'), (1, 0.5, 'WARN'),
                                                     (2, 0.5, 'ERROR'), (0, 3.5, 'STALE')])
def test_row_level_in_words_and_stale_rows(level, age, word):
    s = status('camera_driver: rgb/image_raw', level, 'msg', rate_hz='29.96',
               expected_hz='30.00', dropped='2', latency_p50_ms='3.14159',
               latency_p95_ms='9.5', cpu_percent='41.2')
    assert row(s, age) == ('camera_driver: rgb/image_raw', word, '30.0/30.0', '2', '3.1/9.5',
                           '41.2', 'msg')


def test_table_has_a_header_and_a_row_per_status_with_dashes_for_unknowns():
    table = StatusTable()
    msg = DiagnosticArray(status=[status('b: x', 1, 'rate 1.0 Hz < 95 % of 30.0 Hz',
                                         rate_hz='1.00', expected_hz='30.00'),
                                  status('a: y', 0, rate_hz='', expected_hz='')])
    table.add(msg, now=10.0)
    lines = table.render(now=10.5).splitlines()
    assert lines[0].split()[:3] == ['name', 'level', 'rate/exp']
    assert lines[1].startswith('a: y') and '-/-' in lines[1]
    assert lines[2].startswith('b: x') and 'WARN' in lines[2] and lines[2].endswith('30.0 Hz')
    assert 'STALE' in table.render(now=14.0)
    assert format_table([]).count('\n') == 0  # the header alone


def test_status_is_a_subcommand():
    args = build_parser().parse_args(['status', '--once', '--timeout', '3'])
    assert args.once and args.timeout == 3.0 and callable(args.func)


def run_status(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ if env is None else env)
    env['PYTHONPATH'] = str(REPO) + os.pathsep + env.get('PYTHONPATH', '')
    return subprocess.run([sys.executable, '-m', 'stereofas_ros.cli', 'status', *argv],
                          capture_output=True, text=True, env=env, timeout=TIMEOUT)


def test_once_prints_a_row_per_stream_of_a_running_driver(ros_context, spinner, tmp_path):
    spinner.add(CameraDriver(context=ros_context, parameter_overrides=[
        Parameter('fps', value=5.0),
        Parameter('rgb.camera_info_url', value=str(tmp_path / 'rgb.yaml')),
        Parameter('ir.camera_info_url', value=str(tmp_path / 'ir.yaml'))]))
    col = spinner.add(DiagCollector(ros_context))
    assert wait_until(lambda: col.status('camera_driver: rgb/image_raw') is not None,
                      timeout=20.0)
    proc = run_status('--once', '--timeout', '30')
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith('name') and 'p50/p95 ms' in lines[0]
    rows = {line.split('  ')[0]: line for line in lines[1:]}
    for s in ('rgb', 'ir', 'speckle'):
        line = rows[f'camera_driver: {s}/image_raw']
        assert line.split()[2] in ('OK', 'WARN')  # the level, after the two-word name
        assert '/5.0' in line  # rate / expected


def test_exits_1_when_nothing_arrives():
    env = dict(os.environ, ROS_DOMAIN_ID='231')  # a domain where no node of ours runs
    proc = run_status('--once', '--timeout', '1.5', env=env)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert 'no /diagnostics within 1.5 s' in proc.stderr
    assert proc.stdout == ''


def test_a_bad_timeout_is_one_error_line():
    proc = run_status('--timeout', '0')
    assert proc.returncode == 2
    assert proc.stderr.strip() == 'stereofas status: error: expected --timeout > 0, got 0.0'
