"""`stereofas demo` end to end: nodes as separate processes record a readable session.

This checks function (every stream of the pipeline recorded, printed figures agree with the
bag, both readers open it); the rates it reaches are measured by bench/, not asserted here.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from stereofas_ros.bag import read_bag_summary
from stereofas_ros.cli.demo import PROBED
from stereofas_ros.session import read_session_yaml

TOPICS = ('/camera/rgb/image_raw', '/camera/ir/image_raw', '/camera/speckle/image_raw',
          '/camera/rgb/camera_info', '/camera/depth/image_raw', '/camera/depth/camera_info',
          '/camera/aligned/depth/image_raw', '/camera/aligned/ir/image_raw',
          '/camera/aligned/rgbi/image_raw', '/camera/aligned/camera_info')


@pytest.mark.parametrize('graph', ['one-process', 'separate'])
def test_demo_records_a_session(tmp_path, graph):
    out = tmp_path / 'out'
    extra = ['--separate'] if graph == 'separate' else []
    proc = subprocess.run(
        [sys.executable, '-m', 'stereofas_ros.cli', 'demo', '--seconds', '4', '--out', str(out),
         *extra], capture_output=True, text=True, timeout=240, env=dict(os.environ))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    m = re.search(r'^bag: (.+)$', proc.stdout, re.M)
    assert m, proc.stdout
    bag = m.group(1)
    summary = read_bag_summary(bag)
    for topic in TOPICS:
        n = summary['topics'][topic]['count']
        assert n >= 3, (topic, n)
        # The printed line: topic, the bag's count, a rate, the drops, the latency
        # percentiles at the demo's raw subscriber (for the topics a viewer shows).
        lat = r'\d+/\d+/\d+' if topic in PROBED else '-'
        assert re.search(rf'^{re.escape(topic)}\s+{n}\s+\d+\.\d\s+\d+\s+{lat}$', proc.stdout,
                         re.M), proc.stdout
    assert summary['topics']['/camera/extrinsics/ir_to_rgb']['count'] == 1
    meta, extra = read_session_yaml(os.path.dirname(bag))
    assert meta.subject_id == 'demo' and meta.attack_type.value == 'live'
    assert set(TOPICS) <= set(extra['topics'])
    assert re.search(r'^CPU \(cores\): .*; total \d+\.\d\d$', proc.stdout, re.M), proc.stdout
    assert ('one process (acquisition)' in proc.stdout) == (graph == 'one-process')
    from mcap.reader import make_reader

    with open(os.path.join(bag, 'bag.mcap'), 'rb') as f:
        stats = make_reader(f).get_summary().statistics
    assert stats.message_count == summary['message_count']
