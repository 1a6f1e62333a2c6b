"""Fault injection, the nodes over DDS: bad messages (a huge camera_info, wrong encodings,
a step that does not fit, stamps going backwards, an unexpected exception in a callback) are
refused or survived with one log line; the node goes on with good input (table-driven)."""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import pytest
from rclpy.parameter import Parameter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # test/: conftest, node helpers

from conftest import wait_until  # noqa: E402
from test_d2c_node import FakeModule, Outputs  # noqa: E402

from stereofas_ros.nodes.d2c_aligner import D2CAligner  # noqa: E402
from stereofas_ros.ros.conversions import camera_info_from_model, numpy_to_image  # noqa: E402
from stereofas_ros.ros.runner import spin_once_guarded  # noqa: E402

T0 = 1_700_000_000_000_000_000
PERIOD = 33_333_333
ALIGNED = 'aligned/depth/image_raw'


class GuardedSpinner:
    """Spins like the node executables do (ros.runner.spin_once_guarded)."""

    def __init__(self, context) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=context)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)

    def _spin(self) -> None:
        while not self._stop and self.executor.context.ok():
            node = next(iter(self.executor.get_nodes()), None)
            if node is None:
                time.sleep(0.01)
                continue
            spin_once_guarded(self.executor, self.guarded, 0.05)

    def start(self, guarded) -> None:
        self.guarded = guarded
        self._thread.start()

    def stop(self) -> None:
        self._stop = True
        self._thread.join(timeout=5)
        self.executor.shutdown(timeout_sec=2)


@pytest.fixture(scope='module')
def graph():
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    spinner = GuardedSpinner(ctx)
    fake = FakeModule(ctx)
    aligner = D2CAligner(context=ctx, parameter_overrides=[
        Parameter('sub_qos.reliability', value='reliable'), Parameter('sub_qos.depth', value=20)])
    out = Outputs(ctx)
    for n in (fake, aligner, out):
        spinner.executor.add_node(n)
    spinner.start(aligner)
    fake.publish_extrinsics()
    wanted = [fake.pubs[s][0] for s in fake.pubs] + [fake.pubs['depth'][1], fake.pubs['rgb'][1]]
    assert wait_until(lambda: all(p.get_subscription_count() for p in wanted)
                      and aligner.extrinsics is not None, timeout=10.0)
    try:
        yield fake, aligner, out
    finally:
        spinner.stop()
        for n in (fake, aligner, out):
            n.destroy_node()
        rclpy.shutdown(context=ctx)


def _huge_info(fake, stamp):
    info = camera_info_from_model(fake.rig.ir, stamp=stamp, frame_id='camera_ir_optical_frame')
    info.width = info.height = 100000
    return {'depth_info': info}


def _depth_encoding(fake, stamp):
    f = fake.cam.render(0)
    return {'depth': numpy_to_image(f.ir, 'rgb8' if f.ir.ndim == 3 else 'mono8', stamp=stamp,
                                    frame_id='camera_ir_optical_frame')}


def _step_mismatch(fake, stamp):
    f = fake.cam.render(0)
    img = numpy_to_image(f.depth_ir_mm, '16UC1', stamp=stamp, frame_id='camera_ir_optical_frame')
    img.step = img.step + 2  # data no longer step * height
    return {'depth': img}


def _size_mismatch(fake, stamp):
    info = camera_info_from_model(fake.rig.ir.scaled(320, 200), stamp=stamp,
                                  frame_id='camera_ir_optical_frame')
    return {'depth_info': info}


def _nan_k(fake, stamp):
    info = camera_info_from_model(fake.rig.ir, stamp=stamp, frame_id='camera_ir_optical_frame')
    info.k[0] = float('nan')
    return {'depth_info': info}


NODE_CASES = [
    ('huge camera_info', _huge_info),
    ('depth in an IR encoding', _depth_encoding),
    ('step mismatch', _step_mismatch),
    ('camera_info of another size', _size_mismatch),
    ('NaN in K', _nan_k),
]


def _publish(fake, index, stamp, **bad):
    depth = bad.get('depth')
    if depth is None:
        return fake.publish(index, stamp, depth_info=bad.get('depth_info'))
    # a bad depth image: publish the rest as usual, then the bad image
    f = fake.cam.render(index)
    for s in ('ir', 'rgb'):
        fake.pubs[s][1].publish(camera_info_from_model(getattr(fake.rig, s), stamp=stamp))
    fake.pubs['depth'][1].publish(camera_info_from_model(fake.rig.ir, stamp=stamp))
    fake.pubs['ir'][0].publish(numpy_to_image(f.ir, 'mono8', stamp=stamp))
    fake.pubs['rgb'][0].publish(numpy_to_image(f.rgb, 'rgb8', stamp=stamp))
    fake.pubs['depth'][0].publish(depth)
    return f


@pytest.mark.parametrize('name,make', NODE_CASES, ids=[c[0] for c in NODE_CASES])
def test_bad_message_refused_then_good_frames_flow(graph, name, make):
    fake, aligner, out = graph
    base = T0 + NODE_CASES.index((name, make)) * 10 * 1_000_000_000
    rejected = aligner.rejected
    t = time.monotonic()
    _publish(fake, 0, base, **make(fake, base))
    assert wait_until(lambda: aligner.rejected == rejected + 1, timeout=10.0), name
    good = [base + (i + 1) * PERIOD for i in range(3)]
    for i, s in enumerate(good):
        fake.publish(i, s)
    assert wait_until(lambda: set(good) <= set(out.stamps(ALIGNED)), timeout=15.0), name
    assert base not in out.stamps(ALIGNED)
    assert aligner.rejected == rejected + 1
    assert time.monotonic() - t < 15.0


def test_stamps_backwards_start_a_new_timeline(graph):
    """Issue 14 item 2 (done in pipeline/sync.py): a clock reset does not stop alignment."""
    fake, aligner, out = graph
    late = [T0 + 100 * 1_000_000_000 + i * PERIOD for i in range(3)]
    early = [T0 - 100 * 1_000_000_000 + i * PERIOD for i in range(3)]  # 200 s back
    resets = aligner.sync.resets
    for i, s in enumerate(late + early):
        fake.publish(i, s)
        time.sleep(0.05)
    assert wait_until(lambda: set(late + early) <= set(out.stamps(ALIGNED)), timeout=15.0)
    assert aligner.sync.resets == resets + 1


def test_unexpected_exception_is_survived_counted_and_in_diagnostics(graph, monkeypatch):
    fake, aligner, out = graph
    errors = getattr(aligner, 'callback_errors', 0)
    real = aligner.stage.run
    calls = []

    def once(*a, **k):
        calls.append(1)
        if len(calls) == 1:
            raise ValueError('injected fault')
        return real(*a, **k)

    monkeypatch.setattr(aligner.stage, 'run', once)
    base = T0 + 300 * 1_000_000_000
    stamps = [base + i * PERIOD for i in range(4)]
    for i, s in enumerate(stamps):
        fake.publish(i, s)
        time.sleep(0.05)
    assert wait_until(lambda: set(stamps[1:]) <= set(out.stamps(ALIGNED)), timeout=15.0)
    assert aligner.callback_errors == errors + 1
    status = {s.name: s for s in aligner.diag.publish().status}['d2c_aligner: errors']
    values = {kv.key: kv.value for kv in status.values}
    assert values['errors'] == str(errors + 1)
    assert values['last_error'] == 'ValueError: injected fault'
    assert status.level == b'\x01'


def test_unnormalised_quaternion_is_refused_and_the_old_extrinsics_kept(graph):
    from stereofas_ros.ros.conversions import transform_from_extrinsics

    fake, aligner, out = graph
    before = aligner.extrinsics
    bad = transform_from_extrinsics(fake.rig.T_rgb_from_ir)
    r = bad.transform.rotation
    r.x, r.y, r.z, r.w = r.x * 3, r.y * 3, r.z * 3, r.w * 3  # norm 3: not normalised silently
    fake.ext_pub.publish(bad)
    time.sleep(0.5)
    assert aligner.extrinsics is before
    base = T0 + 400 * 1_000_000_000
    fake.publish(0, base)
    assert wait_until(lambda: base in out.stamps(ALIGNED), timeout=15.0)
    fake.publish_extrinsics()  # the good one again (latched for later tests)
