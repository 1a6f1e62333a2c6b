"""/diagnostics over real DDS: what the driver, depth, aligner and recorder nodes publish, the
levels at the set rate, a stalled stream turning ERROR, and /diagnostics in the recorded bag."""

from __future__ import annotations

from conftest import read_bag_messages, wait_until
from diagnostic_msgs.msg import DiagnosticArray
from diagnostics_helpers import LEVEL_ERROR, LEVEL_OK, DiagCollector, FailingSource
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message

from stereofas_ros.nodes.camera_driver import CameraDriver
from stereofas_ros.nodes.d2c_aligner import D2CAligner
from stereofas_ros.nodes.session_recorder import SessionRecorder
from stereofas_ros.nodes.speckle_depth import SpeckleDepthNode

DRIVER = [f'camera_driver: {s}/image_raw' for s in ('rgb', 'ir', 'speckle')]
DEPTH = 'speckle_depth: depth/image_raw'
ALIGNED = 'd2c_aligner: aligned/depth/image_raw'
KEYS = {'rate_hz', 'expected_hz', 'count', 'dropped', 'latency_p50_ms', 'latency_p95_ms',
        'cpu_percent'}
FAST = {'diagnostics.period_s': 0.5}


def measured(kv: dict[str, str]) -> bool:
    """The window has its figures (a rate is measured from the second message on)."""
    return bool(kv.get('rate_hz')) and int(kv.get('count', 0)) >= 5


def overrides(**params) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in {**FAST, **params}.items()]


def make_driver(ctx, tmp_path, **params) -> CameraDriver:
    return CameraDriver(context=ctx, parameter_overrides=overrides(
        **{'rgb.camera_info_url': str(tmp_path / 'rgb.yaml'),
           'ir.camera_info_url': str(tmp_path / 'ir.yaml'), **params}))


def test_driver_statuses_ok_at_the_set_rate_then_error_when_the_source_stops(
        ros_context, spinner, tmp_path):
    # A low rate: this checks names, keys and levels on a loaded machine, not speed.
    driver = spinner.add(make_driver(ros_context, tmp_path, fps=5.0))
    col = spinner.add(DiagCollector(ros_context))
    assert wait_until(lambda: col.levels_are(DRIVER, LEVEL_OK) and all(
        measured(col.values(n)) for n in DRIVER), timeout=30.0), \
        {n: (col.level(n), col.status(n) and col.status(n).message) for n in DRIVER}
    for name in DRIVER:
        status = col.status(name)
        assert status.hardware_id == '/camera'
        assert status.message == 'OK'
        kv = col.values(name)
        assert KEYS <= set(kv), kv
        assert float(kv['expected_hz']) == 5.0
        assert 0.95 * 5.0 <= float(kv['rate_hz']) <= 1.05 * 5.0
        assert kv['dropped'] == '0'
        # capture-to-publish: conversion and publication of one frame
        assert 0.0 <= float(kv['latency_p50_ms']) <= float(kv['latency_p95_ms']) < 1000.0
        assert float(kv['cpu_percent']) > 0.0
    # the device goes away: no frames, every grab fails and counts as a drop
    driver.source = FailingSource()
    assert wait_until(lambda: col.levels_are(DRIVER, LEVEL_ERROR), timeout=20.0), \
        {n: col.level(n) for n in DRIVER}
    for name in DRIVER:
        assert col.status(name).message.startswith('stopped: no message for')
        assert int(col.values(name)['dropped']) > 0


def test_depth_and_aligner_statuses(ros_context, spinner, tmp_path):
    budget = {'diagnostics.latency_budget_ms': 5000.0}  # timing is not what this checks
    spinner.add(make_driver(ros_context, tmp_path, fps=2.0))
    spinner.add(SpeckleDepthNode(context=ros_context, parameter_overrides=overrides(**budget)))
    spinner.add(D2CAligner(context=ros_context, parameter_overrides=overrides(**budget)))
    col = spinner.add(DiagCollector(ros_context))
    assert wait_until(lambda: col.levels_are([DEPTH, ALIGNED], LEVEL_OK) and all(
        measured(col.values(n)) for n in (DEPTH, ALIGNED)), timeout=60.0), \
        {n: col.status(n) for n in (DEPTH, ALIGNED)}
    depth, aligned = col.values(DEPTH), col.values(ALIGNED)
    for kv, stage in ((depth, 'depth'), (aligned, 'align')):
        assert KEYS | {'input_hz', f'stage_{stage}_p50_ms', f'stage_{stage}_p95_ms',
                       'queue_sync'} <= set(kv), kv
        assert 0.0 < float(kv[f'stage_{stage}_p50_ms']) <= float(kv[f'stage_{stage}_p95_ms'])
        # no expected rate given: the input's (the driver's 2 Hz; arrival times jitter)
        assert abs(float(kv['expected_hz']) - 2.0) < 0.5
        assert abs(float(kv['rate_hz']) - 2.0) < 0.5
        # latency = publish time - capture stamp: at least the stage's own time
        assert float(kv['latency_p50_ms']) >= float(kv[f'stage_{stage}_p50_ms']) * 0.5
        assert int(kv['queue_sync']) >= 0
    assert col.status(DEPTH).hardware_id == col.status(ALIGNED).hardware_id == '/camera'


def test_recorder_statuses_and_diagnostics_in_the_bag(ros_context, spinner, tmp_path):
    spinner.add(make_driver(ros_context, tmp_path, fps=5.0))
    rec = spinner.add(SessionRecorder(context=ros_context, parameter_overrides=overrides(**{
        'output_dir': str(tmp_path / 'sessions'), 'subject_id': 's1'})))
    col = spinner.add(DiagCollector(ros_context))
    ok, msg = rec.start()
    assert ok, msg
    folder = rec.session.folder
    names = [f'session_recorder: {s}/image_raw' for s in ('rgb', 'ir', 'speckle')]
    assert wait_until(lambda: col.levels_are(names, LEVEL_OK) and measured(
        col.values(names[0])), timeout=30.0), \
        {n: col.status(n) for n in names}
    kv = col.values(names[0])
    assert KEYS <= set(kv)
    assert float(kv['latency_p50_ms']) >= 0.0  # stamp (from the raw CDR) to receive
    assert kv['dropped'] == '0' and int(kv['count']) > 0
    assert col.status('session_recorder: rgb/camera_info') is not None
    assert col.status('session_recorder: extrinsics/ir_to_rgb') is None  # latched: no rate
    assert wait_until(lambda: rec.session.bag.counts.get('/diagnostics', 0) >= 3,
                      timeout=20.0)
    ok, msg = rec.stop()
    assert ok, msg
    assert '/diagnostics:' in msg
    msgs = read_bag_messages(folder / 'bag')
    arrays = [deserialize_message(raw, DiagnosticArray) for _, raw in msgs['/diagnostics']]
    recorded = {s.name for a in arrays for s in a.status}
    assert set(DRIVER) <= recorded
    assert names[0] in recorded  # the recorder's own statuses are in its bag too
    # after the session its streams are gone from its statuses (not turned ERROR)
    col.clear()
    assert wait_until(lambda: len(col.arrays) >= 6, timeout=10.0)  # both nodes at 2 Hz
    with col.lock:
        later = {s.name for a in col.arrays for s in a.status}
    assert not any(n.startswith('session_recorder') for n in later), later
    assert set(DRIVER) <= later
