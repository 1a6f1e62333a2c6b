"""Fault injection, files: no write follows a symlink (.bak, temp file, the file itself,
session.yaml), a full filesystem fails a recorder start without leaving anything behind and
ends a running recording with what was written kept (table-driven where it is a table)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from conftest import wait_until  # noqa: E402
from test_recorder_node import trigger  # noqa: E402

from stereofas_ros.camera import default_rig_dir, load_rig, save_camera_model  # noqa: E402
from stereofas_ros.errors import StereofasError  # noqa: E402
from stereofas_ros.files import UnsafePathError, atomic_write_text  # noqa: E402
from stereofas_ros.nodes.session_recorder import SessionRecorder  # noqa: E402
from stereofas_ros.ros.conversions import numpy_to_image  # noqa: E402
from stereofas_ros.session import SessionMetadata, read_session_yaml  # noqa: E402
from stereofas_ros.session.session_file import write_session_yaml  # noqa: E402

RIG = load_rig(default_rig_dir())


def _bak_symlink(t: Path):
    save_camera_model(t / 'ir.yaml', RIG.ir)
    os.symlink(t / 'victim', t / 'ir.yaml.bak')
    save_camera_model(t / 'ir.yaml', RIG.rgb)
    assert (t / 'ir.yaml.bak').is_file() and not (t / 'ir.yaml.bak').is_symlink()
    assert 'image_height: 400' in (t / 'ir.yaml.bak').read_text()  # the previous file
    return None


def _bak_dangling(t: Path):
    save_camera_model(t / 'ir.yaml', RIG.ir)
    os.symlink(t / 'nowhere' / 'x', t / 'ir.yaml.bak')
    save_camera_model(t / 'ir.yaml', RIG.rgb)
    assert not (t / 'nowhere').exists() and not (t / 'ir.yaml.bak').is_symlink()
    return None


def _file_symlink(t: Path):
    os.symlink(t / 'victim', t / 'ir.yaml')
    save_camera_model(t / 'ir.yaml', RIG.ir)


def _file_folder(t: Path):
    (t / 'ir.yaml').mkdir()
    atomic_write_text(t / 'ir.yaml', 'x')


def _session_yaml_symlink(t: Path):
    os.symlink(t / 'victim', t / 'session.yaml')
    write_session_yaml(t, SessionMetadata.create(subject_id='s1', attack_type='live'), {})


SYMLINK_CASES = [
    ('.bak is a symlink', _bak_symlink, None),
    ('.bak is a dangling symlink', _bak_dangling, None),
    ('the file is a symlink', _file_symlink, 'got a symlink (not followed)'),
    ('the file is a folder', _file_folder, 'got a folder'),
    ('session.yaml is a symlink', _session_yaml_symlink, 'got a symlink'),
]


@pytest.mark.parametrize('name,act,error', SYMLINK_CASES, ids=[c[0] for c in SYMLINK_CASES])
def test_no_write_follows_a_symlink(tmp_path, name, act, error):
    (tmp_path / 'victim').write_text('precious')
    if error is None:
        act(tmp_path)
    else:
        with pytest.raises((StereofasError, OSError)) as exc:
            act(tmp_path)
        assert error in str(exc.value)
    assert (tmp_path / 'victim').read_text() == 'precious'
    assert not [p for p in tmp_path.iterdir() if p.name.endswith('.tmp')]


def test_unsafe_path_error_is_both_kinds():
    assert issubclass(UnsafePathError, StereofasError) and issubclass(UnsafePathError, OSError)


# -- a full filesystem: RLIMIT_FSIZE in a subprocess (EFBIG, as ENOSPC would) ----------------

FULL_START = textwrap.dedent("""
    import resource, signal, sys
    from pathlib import Path
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))
    from stereofas_ros.ros.recording import RECORDING_SPECS, RIG_DIR_SPEC, open_session
    p = {s.name: s.default for s in RECORDING_SPECS + [RIG_DIR_SPEC]}
    p['output_dir'] = sys.argv[1]
    try:
        open_session(p)
    except Exception as exc:
        print(type(exc).__name__, exc)
        sys.exit(3)
""")


def test_full_filesystem_at_start_leaves_nothing(tmp_path):
    out = tmp_path / 'sessions'
    out.mkdir()
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, '-c', FULL_START, str(out), '2048'], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert 'File too large' in proc.stdout
    assert list(out.iterdir()) == []  # the session folder went again


FULL_BAG = textwrap.dedent("""
    import resource, signal, sys
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    from stereofas_ros.bag import BagWriter
    bag = BagWriter(sys.argv[1])
    bag.add_topic('/t', 'std_msgs/msg/String')
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))
    n = 0
    try:
        for n in range(100000):
            data = bytes([0, 1, 0, 0]) + (200).to_bytes(4, 'little') + bytes([65 + n % 26]) * 200
            bag.write('/t', 1_000_000_000 + n * 1_000_000, data)
    except Exception as exc:
        print(n, type(exc).__name__, exc, flush=True)
        sys.exit(3)
""")


def test_full_filesystem_while_writing_a_bag_then_repair(tmp_path):
    from stereofas_ros.bag import read_bag_summary, repair_bag

    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, '-c', FULL_BAG, str(tmp_path / 'bag'),
                           str(3 << 20)], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    written = int(proc.stdout.split()[0])
    assert 'File too large' in proc.stdout
    repair_bag(tmp_path / 'bag')
    got = read_bag_summary(tmp_path / 'bag')['message_count']
    # every message of the closed chunks is back (a chunk is closed at 1 MiB: ~4900 messages)
    assert written - 5000 <= got <= written, (written, got)


class _Full(OSError):
    pass


def test_recorder_stops_on_a_full_disk_and_can_start_again(ros_context, spinner, tmp_path,
                                                           monkeypatch):
    node = spinner.add(Node('fake', namespace='camera', context=ros_context))
    pub = node.create_publisher(Image, 'rgb/image_raw',
                                QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
    rec = spinner.add(SessionRecorder(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 's')),
        Parameter('qos.reliability', value='reliable'), Parameter('subject_id', value='s1')]))
    assert trigger(node, '/camera/recorder/start').success
    folder = rec.session.folder
    assert wait_until(lambda: '/camera/rgb/image_raw' in rec.session.subscriptions, 10.0)
    assert wait_until(lambda: pub.get_subscription_count() > 0, 10.0)
    img = numpy_to_image(__import__('numpy').zeros((4, 4), 'uint8'), 'mono8', stamp=1)
    for _ in range(3):
        pub.publish(img)
    assert wait_until(lambda: rec.session.bag.message_count >= 3, 10.0)

    def full(*a, **k):
        raise _Full(28, 'No space left on device')

    monkeypatch.setattr(rec.session.bag, 'write', full)
    pub.publish(img)
    assert wait_until(lambda: rec.session is None, 10.0)  # stopped, not "still recording"
    assert wait_until(lambda: 'stop_reason' in read_session_yaml(folder)[1], 10.0)
    _, rest = read_session_yaml(folder)
    assert rest['stop_reason'].startswith('write failed on /camera/rgb/image_raw:')
    assert 'No space left on device' in rest['stop_reason']
    assert rest['topics']['/camera/rgb/image_raw']['count'] == 3
    resp = trigger(node, '/camera/recorder/start')  # a new session, not "already recording"
    assert resp.success, resp.message
    assert rec.session.folder != folder
    assert trigger(node, '/camera/recorder/stop').success


def test_acquisition_stops_on_a_full_disk(ros_context, spinner, tmp_path, monkeypatch):
    """The one-process graph writes from its bag thread: a failed write ends the session
    (stop_reason in session.yaml), it does not go on recording."""
    from stereofas_ros.nodes.acquisition import Acquisition

    node = spinner.add(Acquisition(context=ros_context, parameter_overrides=[
        Parameter('output_dir', value=str(tmp_path / 's')), Parameter('fps', value=5.0),
        Parameter('subject_id', value='s1')]))
    ok, msg = node.start()
    assert ok, msg
    rec = node.recording
    assert wait_until(lambda: rec.bag.message_count >= 5, 30.0)

    def full(*a, **k):
        raise _Full(28, 'No space left on device')

    monkeypatch.setattr(rec.bag, 'write', full)
    assert wait_until(lambda: node.recording is None, 15.0)
    assert wait_until(lambda: 'stop_reason' in read_session_yaml(rec.folder)[1], 15.0)
    reason = read_session_yaml(rec.folder)[1]['stop_reason']
    assert reason.startswith('write failed on /camera/') and 'No space left' in reason
