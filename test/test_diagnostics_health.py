"""The health figures behind /diagnostics (pure, a fake clock): rates, latencies, stage times,
drops, CPU, and the level rule."""

from __future__ import annotations

import pytest

from stereofas_ros.errors import ConfigError
from stereofas_ros.pipeline import (
    Health,
    HealthRule,
    Level,
    StreamFigures,
    cdr_header_stamp_ns,
    judge,
)
from stereofas_ros.pipeline.health import RateMeter, WindowedSamples

S = 1_000_000_000  # ns
MS = 1_000_000


class FakeClock:
    """Monotonic and wall time in ns (the wall runs 1000 s ahead), CPU seconds."""

    def __init__(self) -> None:
        self.t = 0
        self.cpu = 0.0

    def mono(self) -> int:
        return self.t

    def wall(self) -> int:
        return self.t + 1000 * S

    def process(self) -> float:
        return self.cpu

    def advance(self, ns: int) -> None:
        self.t += ns


def make_health(**rule) -> tuple[Health, FakeClock]:
    clk = FakeClock()
    return Health(HealthRule(**rule), clock=clk.mono, wall=clk.wall,
                  process_clock=clk.process), clk


def run_stream(health: Health, clk: FakeClock, name: str, hz: float, seconds: float,
               latency_ms: float = 0.0) -> None:
    """Tick ``name`` at ``hz`` for ``seconds``; each message's stamp is latency_ms old."""
    period = int(round(S / hz))
    for _ in range(int(round(seconds * hz))):
        clk.advance(period)
        health.stream(name).tick(clk.wall() - int(latency_ms * MS))


def figures(health: Health) -> dict[str, StreamFigures]:
    return {f.name: f for f in health.report().streams}


# ---------------------------------------------------------------------------- the rule

RULE = HealthRule(min_rate_fraction=0.95, latency_budget_ms=100.0, stall_s=3.0,
                  stall_periods=5.0, window_s=2.0)
F = StreamFigures  # brevity in the table

JUDGE_CASES = [
    # figures, expected level, words in the message
    (F('a', rate_hz=30.0, expected_hz=30.0, count=300, silent_s=0.03,
       latency_ms=(10.0, 20.0)), Level.OK, 'OK'),
    (F('a', rate_hz=28.6, expected_hz=30.0, count=300, silent_s=0.03), Level.OK, 'OK'),
    (F('a', rate_hz=28.4, expected_hz=30.0, count=300, silent_s=0.03), Level.WARN,
     'rate 28.4 Hz < 95 % of 30.0 Hz'),
    # no expected rate given: the input's rate is expected
    (F('a', rate_hz=20.0, input_hz=30.0, count=300, silent_s=0.03), Level.WARN,
     'of 30.0 Hz'),
    (F('a', rate_hz=20.0, count=300, silent_s=0.03), Level.OK, 'OK'),
    (F('a', rate_hz=30.0, expected_hz=30.0, count=300, silent_s=0.03,
       latency_ms=(50.0, 120.0)), Level.WARN, 'latency p95 120.0 ms > budget 100 ms'),
    (F('a', rate_hz=30.0, count=300, silent_s=0.03, stages={'depth': (80.0, 101.0)}),
     Level.WARN, 'stage depth p95 101.0 ms'),
    (F('a', rate_hz=30.0, count=300, silent_s=0.03, dropped=7, dropped_recent=2),
     Level.WARN, '2 dropped in the last 2 s'),
    (F('a', rate_hz=30.0, count=300, silent_s=0.03, dropped=7, dropped_recent=0),
     Level.OK, 'OK'),
    (F('a', count=0), Level.WARN, 'no messages yet'),
    # stopped: 3 s at 30 Hz, 5 periods at 1 Hz
    (F('a', rate_hz=0.0, expected_hz=30.0, count=300, silent_s=3.1), Level.ERROR,
     'stopped: no message for 3.1 s'),
    (F('a', rate_hz=0.0, expected_hz=30.0, count=300, silent_s=2.9), Level.WARN, 'rate 0.0'),
    (F('a', rate_hz=1.0, expected_hz=1.0, count=10, silent_s=4.0), Level.OK, 'OK'),
    (F('a', rate_hz=0.0, expected_hz=1.0, count=10, silent_s=5.5), Level.ERROR, 'stopped'),
    # a group of stages only never stalls
    (F('depth', is_stream=False, stages={'depth': (5.0, 9.0)}), Level.OK, 'OK'),
    # several problems in one message
    (F('a', rate_hz=10.0, expected_hz=30.0, count=300, silent_s=0.1,
       latency_ms=(150.0, 200.0)), Level.WARN, 'Hz; latency p95'),
]


@pytest.mark.parametrize(('figs', 'level', 'words'), JUDGE_CASES)
def test_judge(figs, level, words):
    got_level, message = judge(figs, RULE)
    assert got_level == level
    assert words in message


def test_no_latency_budget_means_no_latency_check():
    f = F('a', rate_hz=30.0, count=300, silent_s=0.03, latency_ms=(5000.0, 9000.0),
          stages={'d': (500.0, 900.0)})
    assert judge(f, HealthRule(latency_budget_ms=0.0)) == (Level.OK, 'OK')


@pytest.mark.parametrize('kwargs', [{'min_rate_fraction': 1.5}, {'latency_budget_ms': -1.0},
                                    {'stall_s': -1.0}, {'window_s': 0.0}])
def test_bad_rule_is_refused(kwargs):
    with pytest.raises(ConfigError, match='expected'):
        HealthRule(**kwargs)


@pytest.mark.parametrize(('expected', 'timeout'), [(None, 3.0), (30.0, 3.0), (1.0, 5.0),
                                                   (0.1, 50.0)])
def test_stall_timeout_is_the_longer_of_seconds_and_periods(expected, timeout):
    assert RULE.stall_timeout_s(expected) == pytest.approx(timeout)


# ---------------------------------------------------------------------------- the meters

@pytest.mark.parametrize(('hz', 'seconds'), [(30.0, 5.0), (10.0, 3.0), (1.0, 10.0),
                                             (100.0, 2.5)])
def test_rate_meter_measures_a_steady_rate(hz, seconds):
    meter = RateMeter(2 * S)
    t = 0
    for _ in range(int(seconds * hz)):
        t += int(round(S / hz))
        meter.tick(t)
    assert meter.rate_hz(t) == pytest.approx(hz, rel=1e-3)
    assert meter.count == int(seconds * hz)


def test_rate_meter_before_and_after_messages():
    meter = RateMeter(2 * S)
    assert meter.rate_hz(0) is None  # nothing yet
    meter.tick(1 * S)
    assert meter.rate_hz(int(1.5 * S)) is None  # one message: not measured yet
    assert meter.rate_hz(4 * S) == 0.0  # a window later, still one: zero
    for k in range(10):
        meter.tick(5 * S + k * S // 10)
    assert meter.rate_hz(6 * S) == pytest.approx(10.0)
    assert meter.rate_hz(20 * S) == 0.0  # the window has emptied


def test_a_slow_stream_is_measured_over_its_last_ten_messages():
    meter = RateMeter(2 * S)
    jitter = [0, 300, -200, 100, 0, -300, 200, 0, 100, -100, 300, 0]  # ms, arrival times
    for k, j in enumerate(jitter):
        meter.tick(k * S // 2 + j * MS)
    # the last 2 s hold 4 messages (2.1 Hz with this jitter); the last 10 give 1.9 Hz
    assert meter.rate_hz(11 * S // 2 + 100 * MS) == pytest.approx(9 / 4.7)
    # silent for longer than the window: 0, not the last rate
    assert meter.rate_hz(8 * S + 100 * MS) == 0.0


def test_windowed_percentiles_forget_old_samples():
    w = WindowedSamples(2 * S)
    for k in range(1, 101):
        w.add(k * MS, float(k))
    assert w.percentiles(100 * MS) == pytest.approx((50.5, 95.05))
    w.add(3 * S, 1000.0)
    assert w.percentiles(3 * S) == (1000.0, 1000.0)  # the first 100 are over 2 s old
    assert w.percentiles(10 * S) is None


def test_stream_figures_rate_latency_and_ok_level():
    health, clk = make_health()
    health.stream('rgb/image_raw', expected_hz=30.0)
    run_stream(health, clk, 'rgb/image_raw', 30.0, 5.0, latency_ms=12.0)
    f = figures(health)['rgb/image_raw']
    assert f.rate_hz == pytest.approx(30.0, rel=1e-3)
    assert f.expected_hz == 30.0
    assert f.count == 150
    assert f.latency_ms == pytest.approx((12.0, 12.0))
    assert (f.level, f.message) == (Level.OK, 'OK')


def test_a_slow_stream_warns_and_a_stopped_one_turns_error():
    health, clk = make_health()
    health.stream('ir/image_raw', expected_hz=30.0)
    run_stream(health, clk, 'ir/image_raw', 25.0, 4.0)
    f = figures(health)['ir/image_raw']
    assert f.level == Level.WARN and 'rate 25.0 Hz' in f.message
    clk.advance(2 * S)
    assert figures(health)['ir/image_raw'].level == Level.WARN  # silent 2 s: not yet stopped
    clk.advance(int(1.5 * S))
    f = figures(health)['ir/image_raw']
    assert f.level == Level.ERROR and f.message == 'stopped: no message for 3.5 s'
    assert f.rate_hz == 0.0
    run_stream(health, clk, 'ir/image_raw', 30.0, 3.0)  # it comes back
    assert figures(health)['ir/image_raw'].level == Level.OK


def test_expected_rate_callable_and_input_rate():
    health, clk = make_health()
    fps = {'v': 30.0}
    health.stream('a', expected_hz=lambda: fps['v'])
    out = health.stream('depth/image_raw')
    for k in range(90):  # input at 30 Hz, every third frame lost
        clk.advance(S // 30)
        out.tick_input()
        health.stream('a').tick()
        if k % 3:
            out.tick()
    figs = figures(health)
    assert figs['a'].level == Level.OK
    assert figs['depth/image_raw'].input_hz == pytest.approx(30.0, rel=1e-2)
    assert figs['depth/image_raw'].expected == pytest.approx(30.0, rel=1e-2)
    assert figs['depth/image_raw'].level == Level.WARN
    fps['v'] = 60.0  # a live fps change moves the expectation
    f = figures(health)['a']
    assert f.expected_hz == 60.0 and f.level == Level.WARN


def test_drops_counted_given_and_recent():
    health, clk = make_health()
    given = {'n': 0}
    health.stream('aligned', dropped=lambda: given['n'])
    run_stream(health, clk, 'aligned', 30.0, 1.0)
    assert figures(health)['aligned'].level == Level.OK
    given['n'] = 3
    health.count_drop('aligned', 2)
    run_stream(health, clk, 'aligned', 30.0, 0.5)
    f = figures(health)['aligned']
    assert (f.dropped, f.dropped_recent, f.level) == (5, 5, Level.WARN)
    run_stream(health, clk, 'aligned', 30.0, 2.5)  # a window without new drops
    f = figures(health)['aligned']
    assert (f.dropped, f.dropped_recent, f.level) == (5, 0, Level.OK)
    given['n'] = 0  # the synchroniser was replaced: its count starts over
    run_stream(health, clk, 'aligned', 30.0, 0.5)
    f = figures(health)['aligned']
    assert (f.dropped, f.dropped_recent) == (2, 0)


def test_stage_times_and_queues():
    health, clk = make_health(latency_budget_ms=50.0)
    for k in range(20):
        with health.stage('depth', stream='depth/image_raw'):
            clk.advance((10 + k) * MS)
        health.stream('depth/image_raw').tick()
    health.set_queue('sync', 3, stream='depth/image_raw')
    depth = {'n': 7}
    health.set_queue('backlog', lambda: depth['n'])
    figs = figures(health)
    f = figs['depth/image_raw']
    assert f.stages['depth'] == pytest.approx((19.5, 28.05))
    assert f.queues == {'sync': 3}
    assert f.level == Level.OK
    assert figs['backlog'].queues == {'backlog': 7}
    assert not figs['backlog'].is_stream and figs['backlog'].level == Level.OK
    with pytest.raises(RuntimeError), health.stage('slow'):
        clk.advance(80 * MS)
        raise RuntimeError('a failed run is timed too')
    f = figures(health)['slow']
    assert f.stages['slow'] == (80.0, 80.0)
    assert f.level == Level.WARN and 'stage slow p95 80.0 ms > budget 50 ms' in f.message


def test_cpu_percent_and_removal():
    health, clk = make_health()
    health.report()
    clk.advance(2 * S)
    clk.cpu += 0.5
    assert health.report().cpu_percent == pytest.approx(25.0)
    health.stream('gone')
    assert 'gone' in health.names
    health.remove('gone')
    assert 'gone' not in health.names


@pytest.mark.parametrize(('data', 'stamp'), [
    (bytes([0, 1, 0, 0]) + (12).to_bytes(4, 'little') + (345).to_bytes(4, 'little') + b'x',
     12 * S + 345),
    (bytes([0, 0, 0, 0]) + (12).to_bytes(4, 'big') + (345).to_bytes(4, 'big'), 12 * S + 345),
    (b'\x00\x01\x00', None),
    (b'\x07\x01' + bytes(12), None),
])
def test_cdr_header_stamp(data, stamp):
    assert cdr_header_stamp_ns(data) == stamp


def test_cdr_header_stamp_of_a_real_image():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import Image

    msg = Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 123_456_789
    assert cdr_header_stamp_ns(serialize_message(msg)) == 1_700_000_000 * S + 123_456_789
