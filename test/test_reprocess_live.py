"""One pipeline, live and offline: a session recorded live with non-default stage parameters
and an 8-bit IR stream (driver, speckle_depth, d2c_aligner and session_recorder as separate
processes over DDS), then ``stereofas process`` on it, reproduces the live depth and aligned
images — because the recorder stored the stage parameters that ran and process uses them."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from conftest import read_bag_messages, wait_until

from stereofas_ros.contract import IMAGE
from stereofas_ros.offline import decode
from stereofas_ros.pipeline import image_array
from stereofas_ros.ros.launch import NodeProcess

# Far from the defaults (block 11, uniqueness 5, residual 0.3, speckle window 100, holes
# filled by footprints, no small-hole fill): with the defaults the depth differs visibly.
MATCHER = {'block_size': 15, 'uniqueness_ratio': 15, 'max_residual': 0.2,
           'speckle_window': 400, 'min_depth_m': 0.3, 'lr_check': -1.0}
ALIGN = {'fill_upsampling_holes': False, 'hole_fill_max_area': 60, 'ir_bits': 9}
COMPARED = ('/camera/depth/image_raw', '/camera/aligned/depth/image_raw')


def _images(bag, topic: str) -> dict[int, np.ndarray]:
    out = {}
    for _, raw in read_bag_messages(bag).get(topic, []):
        msg = decode(raw, IMAGE)
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        out[stamp] = np.array(image_array(msg))
    return out


def _session_yaml(folder) -> dict:
    path = folder / 'session.yaml'
    return yaml.safe_load(path.read_text()) if path.is_file() else {}


@pytest.fixture(scope='module')
def live_session(tmp_path_factory):
    out = tmp_path_factory.mktemp('live')
    env = dict(os.environ)
    nodes = [
        NodeProcess('camera_driver', {'fps': 6.0, 'ir.encoding': 'mono8'}, env=env,
                    log=out / 'driver.log'),
        NodeProcess('speckle_depth', MATCHER, env=env, log=out / 'depth.log'),
        NodeProcess('d2c_aligner', ALIGN, env=env, log=out / 'd2c.log'),
    ]
    sessions = out / 'sessions'
    recorder = None
    try:
        time.sleep(2.0)  # the graph comes up; the recorder also copes with later nodes
        recorder = NodeProcess('session_recorder', {'output_dir': str(sessions),
                                                    'autostart': True, 'subject_id': 's-01'},
                               env=env, log=out / 'recorder.log')

        def folder():
            found = sorted(sessions.glob('*_s-01')) if sessions.is_dir() else []
            return found[0] if found else None

        def recorded() -> bool:
            f = folder()
            return f is not None and {'depth', 'align'} <= set(
                _session_yaml(f).get('pipeline') or {})

        assert wait_until(recorded, 30.0), (out / 'recorder.log').read_text(errors='replace')
        time.sleep(4.0)  # some frames with depth and alignment
        assert all(n.running() for n in nodes + [recorder])
    finally:
        if recorder is not None:
            recorder.stop()
        for n in nodes:
            n.stop()
    return folder()


def test_the_session_records_the_stage_parameters_that_ran(live_session):
    pipeline = _session_yaml(live_session)['pipeline']
    assert {k: pipeline['depth'][k] for k in MATCHER} == MATCHER
    assert pipeline['align'] == ALIGN
    assert pipeline['version'] and 'speckle_depth' in pipeline['source']


def test_process_reproduces_the_live_depth_and_alignment(live_session, tmp_path):
    out = tmp_path / 'again' / 'bag'
    proc = subprocess.run([sys.executable, '-m', 'stereofas_ros.cli', 'process',
                           str(live_session / 'bag'), str(out), '--jobs', '1',
                           '--no-progress'], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'stage parameters: the ones recorded live' in proc.stdout
    compared = 0
    for topic in COMPARED:
        live, again = _images(live_session / 'bag', topic), _images(out, topic)
        common = sorted(set(live) & set(again))
        assert len(common) >= 3, (topic, len(live), len(again))
        for stamp in common:
            a, b = live[stamp].astype(np.int32), again[stamp].astype(np.int32)
            same_validity = np.mean((a > 0) == (b > 0))
            both = (a > 0) & (b > 0)
            within = np.mean(np.abs(a - b)[both] <= 1)
            assert same_validity >= 0.999 and within >= 0.999, (topic, stamp,
                                                               same_validity, within)
            compared += 1
    # And the parameters matter: the defaults give another depth for the same frames.
    default = tmp_path / 'default' / 'params.yaml'
    default.parent.mkdir()
    default.write_text('depth: {}\nalign: {}\n')
    out2 = tmp_path / 'default' / 'bag'
    proc = subprocess.run([sys.executable, '-m', 'stereofas_ros.cli', 'process',
                           str(live_session / 'bag'), str(out2), '--jobs', '1',
                           '--no-progress', '--params', str(default)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f'stage parameters: the parameter file {default}' in proc.stdout
    live, other = _images(live_session / 'bag', COMPARED[0]), _images(out2, COMPARED[0])
    stamp = sorted(set(live) & set(other))[0]
    assert np.mean((live[stamp] > 0) != (other[stamp] > 0)) > 0.01
    assert compared >= 6
