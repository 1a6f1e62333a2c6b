"""The launch files under the real ``ros2 launch``, when a ros2cli venv is there.

The venv is the one ``shared/tools/ros2cli/build.sh PROJECT_DIR VENV`` makes (the ROS 2 "kilted"
wheels plus ros2cli/launch/launch_ros built from source, and this project installed into it).
Where: $STEREOFAS_ROS2_VENV, else /tmp/ros2venv. Without it, or when it installs launch or
config files that differ from this tree's (run build.sh again), the tests skip and say why.
Each run is bounded: a launch is stopped with SIGINT (what Ctrl-C sends) and killed if it
does not end in time.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VENV = Path(os.environ.get('STEREOFAS_ROS2_VENV', '/tmp/ros2venv'))
SHARE = VENV / 'share' / 'stereofas_ros'
START_TIMEOUT_S = 40.0  # until the recorder records the aligned images (2 cores, under load)
RECORD_S = 3.0
STOP_TIMEOUT_S = 20.0


def _venv() -> Path:
    if not (VENV / 'ros2env.sh').is_file():
        pytest.skip(f'no ros2cli venv at {VENV} (set STEREOFAS_ROS2_VENV or run'
                    f' shared/tools/ros2cli/build.sh {ROOT} {VENV})')
    ours = sorted(ROOT.glob('launch/*.py')) + sorted(ROOT.glob('config/*.yaml'))
    stale = [str(p.relative_to(ROOT)) for p in ours
             if not (SHARE / p.relative_to(ROOT)).is_file()
             or (SHARE / p.relative_to(ROOT)).read_bytes() != p.read_bytes()]
    if stale:
        pytest.skip(f'the venv at {VENV} installs other versions of {stale}: run'
                    f' shared/tools/ros2cli/build.sh {ROOT} {VENV} again')
    return VENV


def _env(tmp_path: Path) -> dict[str, str]:
    """The user's environment, as a shell that sourced ros2env.sh has it (no test paths)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ('PYTHONPATH', 'VIRTUAL_ENV', 'FASTDDS_DEFAULT_PROFILES_FILE')}
    env.update(ROS_HOME=str(tmp_path / 'ros_home'), ROS_LOG_DIR=str(tmp_path / 'ros_log'),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env.setdefault('ROS_DOMAIN_ID', '77')
    return env


def _ros2(venv: Path, args: str) -> list[str]:
    return ['bash', '-c', f'source {venv}/ros2env.sh && exec ros2 {args}']


def _show_args(text: str) -> dict[str, str]:
    """``ros2 launch --show-args`` output -> {argument: description}."""
    found: dict[str, str] = {}
    for block in re.split(r'\n\s*\n', text):
        lines = [ln.strip() for ln in block.strip().splitlines()]
        m = re.fullmatch(r"'([^']+)':", lines[0]) if lines else None
        if m:
            found[m.group(1)] = ' '.join(ln for ln in lines[1:] if not ln.startswith('(default'))
    return found


@pytest.mark.parametrize('name, expected', [
    ('acquisition.launch.py', {'composed', 'source', 'material', 'distance', 'subject_id',
                               'attack_type', 'pai_id', 'lighting', 'operator', 'notes',
                               'record', 'output_dir', 'params_file'}),
    ('replay.launch.py', {'bag', 'rate', 'loop', 'record', 'output_dir'}),
    ('calibration.launch.py', {'source', 'board', 'board_cols', 'board_rows',
                               'board_spacing_m', 'output_dir'}),
    ('demo.launch.py', {'subject_id', 'attack_type', 'record'}),
])
def test_show_args_lists_every_argument_with_a_description(tmp_path, name, expected):
    venv = _venv()
    out = subprocess.run(_ros2(venv, f'launch stereofas_ros {name} --show-args'),
                         env=_env(tmp_path), capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    described = _show_args(out.stdout)
    assert expected <= set(described), out.stdout
    assert all(described.values()), {k: v for k, v in described.items() if not v}


def _recording_aligned(log_path: Path, sessions: Path) -> bool:
    """The recorder says it records the aligned images, or its bag has grown past ~10
    frames of every stream (for a recorder that logs otherwise)."""
    if 'recording /camera/aligned/rgbi/image_raw' in log_path.read_text(errors='replace'):
        return True
    return sum(p.stat().st_size for p in sessions.glob('*/bag/*.mcap')) > 40e6


def _launch_and_record(tmp_path: Path, composed: str) -> Path:
    """ros2 launch acquisition record:=true for a few seconds; the session folder."""
    venv = _venv()
    sessions = tmp_path / 'sessions'
    log_path = tmp_path / 'launch.log'
    args = (f'launch stereofas_ros acquisition.launch.py composed:={composed} record:=true'
            f' fps:=10 subject_id:=01 material:=print notes:="two words"'
            f' output_dir:={sessions}')
    with open(log_path, 'wb') as log:
        proc = subprocess.Popen(_ros2(venv, args), env=_env(tmp_path), cwd=tmp_path,
                                stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline and proc.poll() is None:
            if _recording_aligned(log_path, sessions):
                break
            time.sleep(0.5)
        else:
            pytest.fail(f'the recorder did not record the aligned images within'
                        f' {START_TIMEOUT_S:g} s:\n{log_path.read_text(errors="replace")}')
        time.sleep(RECORD_S)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = log_path.read_text(errors='replace')
    assert proc.returncode == 0, text
    assert 'process has died' not in text, text
    folders = sorted(sessions.iterdir())
    assert len(folders) == 1, text
    return folders[0]


def _check_session(folder: Path) -> None:
    from stereofas_ros.bag import read_bag_summary
    from stereofas_ros.session import read_session_yaml

    assert (folder / 'bag' / 'metadata.yaml').is_file()
    counts = {t: i['count'] for t, i in read_bag_summary(folder / 'bag')['topics'].items()}
    for topic in ('/camera/rgb/image_raw', '/camera/speckle/image_raw',
                  '/camera/depth/image_raw', '/camera/aligned/rgbi/image_raw'):
        assert counts.get(topic, 0) > 0, counts
    metadata, _ = read_session_yaml(folder)
    assert (metadata.subject_id, metadata.attack_type.value) == ('01', 'print')
    assert metadata.notes == 'two words' and metadata.distance_m == 0.5


def test_acquisition_separate_nodes_records_a_session(tmp_path):
    folder = _launch_and_record(tmp_path, 'false')
    _check_session(folder)


def test_acquisition_composed_records_a_session(tmp_path):
    venv = _venv()
    if not (venv / 'lib' / 'stereofas_ros' / 'acquisition').exists():
        pytest.skip(f'the venv at {venv} has no acquisition executable (not in this tree yet)')
    _check_session(_launch_and_record(tmp_path, 'true'))
