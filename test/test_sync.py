"""The stamp synchroniser: exact pairing (one stamp per capture) and approximate pairing, and
time going backwards (a replay that loops) starting a new timeline."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stereofas_ros.errors import ConfigError
from stereofas_ros.pipeline import (
    RESET_AFTER_NS,
    ApproximateSynchronizer,
    ExactSynchronizer,
    SyncedSet,
    make_synchronizer,
)

STREAMS = ('depth', 'ir', 'rgb')
MS = 1_000_000


def interleave(per_stream: dict[str, list[int]], rng: random.Random) -> list[tuple[str, int]]:
    """A random arrival order that keeps each stream's own order."""
    queues = {s: list(v) for s, v in per_stream.items() if v}
    out = []
    while queues:
        s = rng.choice(sorted(queues))
        out.append((s, queues[s].pop(0)))
        if not queues[s]:
            del queues[s]
    return out


def feed(sync, arrivals) -> list[SyncedSet]:
    out = []
    for stream, stamp in arrivals:
        out += sync.push(stream, stamp, (stream, stamp))
    return out


# ---------------------------------------------------------------------------------- exact

def test_exact_pairs_three_streams_arriving_interleaved():
    stamps = [i * 33 * MS for i in range(20)]
    arrivals = interleave({s: stamps for s in STREAMS}, random.Random(1))
    assert arrivals[:3] != [(s, 0) for s in STREAMS]  # really interleaved
    sync = ExactSynchronizer(STREAMS, queue_size=30)
    sets = feed(sync, arrivals)
    assert [s.stamp_ns for s in sets] == stamps
    for s in sets:
        assert s.items == {name: (name, s.stamp_ns) for name in STREAMS}
        assert s['ir'] == ('ir', s.stamp_ns) and s.spread_ns == 0
    assert sync.dropped == dict.fromkeys(STREAMS, 0)
    assert sync.pending == dict.fromkeys(STREAMS, 0)
    assert sync.emitted == 20


def test_exact_a_lost_frame_drops_its_partners_when_a_later_set_completes():
    sync = ExactSynchronizer(STREAMS)
    assert sync.push('depth', 100, 'd1') == []
    assert sync.push('ir', 100, 'i1') == []  # rgb@100 is lost
    assert sync.push('rgb', 200, 'r2') == []
    assert sync.push('ir', 200, 'i2') == []
    assert sync.dropped == dict.fromkeys(STREAMS, 0)
    (s,) = sync.push('depth', 200, 'd2')
    assert s.stamp_ns == 200 and s.items == {'depth': 'd2', 'ir': 'i2', 'rgb': 'r2'}
    assert sync.dropped == {'depth': 1, 'ir': 1, 'rgb': 0}
    assert sync.pending == dict.fromkeys(STREAMS, 0)
    # rgb@100 finally arrives: older than what was emitted, dropped on arrival
    assert sync.push('rgb', 100, 'r1') == []
    assert sync.dropped == {'depth': 1, 'ir': 1, 'rgb': 1}


def test_exact_queue_is_bounded_per_stream():
    sync = ExactSynchronizer(STREAMS, queue_size=4)
    for i in range(10):
        sync.push('rgb', i, i)  # nothing else arrives
    assert sync.pending == {'depth': 0, 'ir': 0, 'rgb': 4}
    assert sync.dropped == {'depth': 0, 'ir': 0, 'rgb': 6}
    # the newest four can still pair
    sync.push('depth', 9, 'd')
    (s,) = sync.push('ir', 9, 'i')
    assert s.items['rgb'] == 9
    assert sync.dropped['rgb'] == 9  # 6 evicted + 6, 7, 8 older than the emitted set


def test_exact_duplicate_stamp_replaces_and_counts():
    sync = ExactSynchronizer(('a', 'b'))
    sync.push('a', 5, 'old')
    sync.push('a', 5, 'new')
    (s,) = sync.push('b', 5, 'b')
    assert s.items == {'a': 'new', 'b': 'b'} and sync.dropped == {'a': 1, 'b': 0}


def test_out_of_order_within_a_stream_before_emission_is_fine():
    sync = ExactSynchronizer(('a', 'b'))
    sync.push('a', 20, 'a20')
    sync.push('a', 10, 'a10')  # reordered, nothing emitted yet: still pairs
    assert [s.stamp_ns for s in sync.push('b', 10, 'b10')] == [10]
    assert [s.stamp_ns for s in sync.push('b', 20, 'b20')] == [20]
    assert sync.dropped == {'a': 0, 'b': 0}


@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(1, 40),
    missing=st.lists(st.tuples(st.sampled_from(STREAMS), st.integers(0, 39)), max_size=25),
    seed=st.integers(0, 2**32 - 1),
)
def test_exact_property(n, missing, seed):
    """For any arrival interleaving (each stream in its own order) and any lost messages:
    exactly the stamps every stream delivered are emitted, in order, with their payloads;
    every message is emitted, dropped or still pending."""
    lost = set(missing)
    per_stream = {s: [i * 1000 for i in range(n) if (s, i) not in lost] for s in STREAMS}
    sync = ExactSynchronizer(STREAMS, queue_size=n + 1)
    sets = feed(sync, interleave(per_stream, random.Random(seed)))
    common = sorted(set.intersection(*(set(v) for v in per_stream.values())))
    assert [s.stamp_ns for s in sets] == common
    assert all(s.items == {k: (k, s.stamp_ns) for k in STREAMS} for s in sets)
    pushed = sum(len(v) for v in per_stream.values())
    assert pushed == 3 * len(sets) + sum(sync.dropped.values()) + sum(sync.pending.values())
    last = common[-1] if common else -1
    for s in STREAMS:  # what is left is newer than the last set; what was older is dropped
        assert sync.pending[s] == sum(t > last for t in per_stream[s])
        assert sync.dropped[s] == sum(t < last and t not in common for t in per_stream[s])

# ---------------------------------------------------------------------------- approximate

def test_approximate_pairs_jittered_streams_within_slop():
    rng = random.Random(4)
    base = [(100 + i * 33) * MS for i in range(30)]
    per_stream = {s: [t + k * 3 * MS + rng.randrange(-2 * MS, 2 * MS) for t in base]
                  for k, s in enumerate(STREAMS)}  # offsets 0, 3, 6 ms +- 2 ms
    sync = ApproximateSynchronizer(STREAMS, slop_ns=10 * MS)
    sets = feed(sync, interleave(per_stream, rng))
    assert len(sets) == 30
    for i, s in enumerate(sets):
        assert s.stamps == {k: per_stream[k][i] for k in STREAMS}  # the right partners
        assert s.spread_ns <= 10 * MS
        assert all(abs(t - s.stamp_ns) <= 10 * MS for t in s.stamps.values())
    assert sync.dropped == dict.fromkeys(STREAMS, 0)


def test_approximate_drops_what_is_beyond_slop():
    sync = ApproximateSynchronizer(('a', 'b'), slop_ns=5 * MS)
    assert sync.push('a', 0, 'a0') == []
    assert sync.push('b', 20 * MS, 'b20') == []  # a0 is 20 ms older: never pairs
    assert sync.dropped == {'a': 1, 'b': 0}
    (s,) = sync.push('a', 22 * MS, 'a22')
    assert s.items == {'a': 'a22', 'b': 'b20'} and s.stamp_ns == 22 * MS
    assert sync.dropped == {'a': 1, 'b': 0}


def test_approximate_faster_stream_extra_frames_are_dropped():
    sync = ApproximateSynchronizer(('fast', 'slow'), slop_ns=4 * MS)
    arrivals = []
    for i in range(10):  # fast at ~60 Hz (16.5 ms), slow at ~30 Hz (33 ms, +1 ms)
        arrivals.append(('fast', int(i * 16.5 * MS)))
        if i % 2 == 0:
            arrivals.append(('slow', int(i * 16.5 * MS) + MS))
    sets = feed(sync, arrivals)
    assert [s.stamps['fast'] for s in sets] == [int(i * 16.5 * MS) for i in range(0, 10, 2)]
    assert sync.dropped['slow'] == 0
    assert sync.dropped['fast'] == 4  # frames 1, 3, 5, 7; frame 9 is still pending
    assert sync.pending == {'fast': 1, 'slow': 0}


def test_approximate_picks_the_closest_to_the_pivot():
    sync = ApproximateSynchronizer(('a', 'b'), slop_ns=10 * MS)
    sync.push('a', 10 * MS, 'a10')
    sync.push('a', 19 * MS, 'a19')
    (s,) = sync.push('b', 20 * MS, 'b20')
    assert s.items == {'a': 'a19', 'b': 'b20'}
    assert sync.dropped == {'a': 1, 'b': 0}  # a10 was skipped over


def test_approximate_queue_is_bounded():
    sync = ApproximateSynchronizer(('a', 'b'), slop_ns=MS, queue_size=3)
    for i in range(8):
        sync.push('a', i * MS, i)
    assert sync.pending == {'a': 3, 'b': 0} and sync.dropped == {'a': 5, 'b': 0}


def test_approximate_late_message_is_dropped():
    sync = ApproximateSynchronizer(('a', 'b'), slop_ns=MS)
    sync.push('a', 10 * MS, 1)
    assert len(sync.push('b', 10 * MS, 2)) == 1
    assert sync.push('a', 5 * MS, 3) == []
    assert sync.dropped == {'a': 1, 'b': 0}


@settings(max_examples=200, deadline=None)
@given(
    stamps=st.dictionaries(st.sampled_from(STREAMS),
                           st.lists(st.integers(0, 10**9), max_size=30, unique=True),
                           min_size=3, max_size=3),
    slop=st.integers(0, 50 * MS),
    seed=st.integers(0, 2**32 - 1),
)
def test_approximate_property(stamps, slop, seed):
    """Every set lies within slop of its pivot, each stream's stamps increase from set to set,
    payloads belong to their stamps, and every message is emitted, dropped or pending."""
    per_stream = {s: sorted(v) for s, v in stamps.items()}
    sync = ApproximateSynchronizer(STREAMS, slop_ns=slop, queue_size=31)
    sets = feed(sync, interleave(per_stream, random.Random(seed)))
    for s in sets:
        assert all(abs(t - s.stamp_ns) <= slop for t in s.stamps.values())
        assert s.stamp_ns in s.stamps.values()
        assert s.items == {k: (k, t) for k, t in s.stamps.items()}
    for k in STREAMS:
        seq = [s.stamps[k] for s in sets]
        assert seq == sorted(set(seq))
    pushed = sum(len(v) for v in per_stream.values())
    assert pushed == 3 * len(sets) + sum(sync.dropped.values()) + sum(sync.pending.values())


def test_approximate_with_zero_slop_pairs_equal_stamps_like_exact():
    per_stream = {s: [i * 10 for i in range(15) if (i + k) % 4] for k, s in enumerate(STREAMS)}
    arrivals = interleave(per_stream, random.Random(9))
    exact = feed(ExactSynchronizer(STREAMS, 20), arrivals)
    approx = feed(ApproximateSynchronizer(STREAMS, 0, 20), arrivals)
    assert [s.stamp_ns for s in approx] == [s.stamp_ns for s in exact]


# ------------------------------------------------------------------- time going backwards

PERIOD = 33 * MS
LOOP = [1_000_000_000 + i * PERIOD for i in range(30)]  # one pass of a replayed bag


def replayed(passes: int, rng: random.Random, lag: int) -> list[tuple[str, int, int]]:
    """(stream, stamp, pass) of a loop played ``passes`` times: captures in order, each
    message delayed by up to ``lag`` captures at random (each stream keeps its own order)."""
    captures = [(t, k) for k in range(passes) for t in LOOP]
    arrival = sorted((n + rng.uniform(0, lag), j) for n in range(len(captures))
                     for j in range(len(STREAMS)))
    per_stream = {s: list(captures) for s in STREAMS}  # each stream in capture order
    out = []
    for _, j in arrival:
        t, k = per_stream[STREAMS[j]].pop(0)
        out.append((STREAMS[j], t, k))
    return out


def by_pass(sync, arrivals) -> tuple[list[list[int]], list]:
    sets: list[list[int]] = [[] for _ in range(1 + max(k for *_, k in arrivals))]
    resets = []
    for stream, stamp, k in arrivals:
        for synced in sync.push(stream, stamp, (stream, stamp)):
            assert synced.items == {n: (n, t) for n, t in synced.stamps.items()}
            sets[k].append(synced.stamp_ns)
        reset = sync.take_reset()
        if reset is not None:
            resets.append(reset)
    return sets, resets


@pytest.mark.parametrize('make', [lambda: ExactSynchronizer(STREAMS),
                                  lambda: ApproximateSynchronizer(STREAMS, slop_ns=5 * MS)],
                         ids=['exact', 'approximate'])
def test_a_loop_replayed_three_times_keeps_emitting_on_every_pass(make):
    sync = make()
    sets, resets = by_pass(sync, replayed(3, random.Random(0), lag=0))
    assert sets == [LOOP, LOOP, LOOP]  # in order: nothing is lost, not even at the jumps
    assert sync.resets == 2 and [r.count for r in resets] == [1, 2]
    first = resets[0]
    assert (first.stream, first.newest_ns, first.stamp_ns, first.cleared) == (
        STREAMS[0], LOOP[-1], LOOP[0], 0)
    assert 'time went back 0.957 s on depth' in first.describe()
    assert sync.take_reset() is None  # handed out once


@pytest.mark.parametrize('make', [lambda: ExactSynchronizer(STREAMS),
                                  lambda: ApproximateSynchronizer(STREAMS, slop_ns=5 * MS)],
                         ids=['exact', 'approximate'])
@pytest.mark.parametrize('seed', range(5))
def test_a_loop_with_streams_lagging_each_other_resets_once_per_pass(make, seed):
    """Messages delayed by up to 3 captures: the first stream to jump back resets, the others
    follow without a second reset; only the frames around each jump may be lost."""
    sync = make()
    sets, resets = by_pass(sync, replayed(3, random.Random(seed), lag=3))
    assert sync.resets == 2 and len(resets) == 2
    for k, emitted in enumerate(sets):
        assert emitted == sorted(set(emitted)) and set(emitted) <= set(LOOP)
        assert len(emitted) >= len(LOOP) - 4, (k, len(emitted))
    assert sets[2][-1] == LOOP[-1]


def test_without_a_reset_the_second_pass_would_be_dropped():
    # The behaviour this replaces: a threshold beyond the jump keeps the old rule.
    sync = ExactSynchronizer(STREAMS, reset_after_ns=10**12)
    sets, resets = by_pass(sync, replayed(2, random.Random(0), lag=0))
    assert sets == [LOOP, []] and resets == [] and sync.resets == 0
    assert sync.dropped == dict.fromkeys(STREAMS, len(LOOP))


@pytest.mark.parametrize('make', [lambda: ExactSynchronizer(('a', 'b')),
                                  lambda: ApproximateSynchronizer(('a', 'b'), slop_ns=MS)],
                         ids=['exact', 'approximate'])
def test_jitter_within_a_period_is_not_a_reset(make):
    sync = make()
    sync.push('a', 100 * MS, 'a100')
    assert len(sync.push('b', 100 * MS, 'b100')) == 1
    sync.push('a', 133 * MS, 'a133')
    assert sync.push('a', 120 * MS, 'a120') == []  # 13 ms back within a stream: kept apart
    assert sync.push('b', 99 * MS, 'b99') == []  # older than the set emitted: late, dropped
    assert sync.resets == 0 and sync.take_reset() is None
    assert [s.stamp_ns for s in sync.push('b', 133 * MS, 'b133')] == [133 * MS]
    # just under the threshold is still jitter; just over it is a new timeline
    assert sync.push('a', 133 * MS - RESET_AFTER_NS, 'x') == [] and sync.resets == 0
    sync.push('a', 133 * MS - RESET_AFTER_NS - 1, 'y')
    assert sync.resets == 1


def test_the_other_streams_join_a_reset_and_drop_their_stragglers():
    sync = ExactSynchronizer(('a', 'b'))
    for t in (500, 533):
        sync.push('a', t * MS, t)
        sync.push('b', t * MS, t)
    sync.push('a', 566 * MS, 566)  # b@566 is still on its way
    sync.push('a', 0, 'new a0')  # a jumps back first: reset, a@566 cleared
    reset = sync.take_reset()
    assert reset is not None and reset.cleared == 1 and sync.pending == {'a': 1, 'b': 0}
    sync.push('b', 566 * MS, 566)  # the straggler of the old timeline: queued, never paired
    assert sync.pending == {'a': 1, 'b': 1}
    (s,) = sync.push('b', 0, 'new b0')  # b jumps: joins the reset, drops its straggler
    assert s.items == {'a': 'new a0', 'b': 'new b0'}
    assert sync.resets == 1 and sync.take_reset() is None
    assert sync.pending == {'a': 0, 'b': 0} and sync.dropped == {'a': 1, 'b': 1}
    # a stream that first speaks after a reset is on the new timeline: it can start the next
    late = ExactSynchronizer(('a', 'b'))
    late.push('a', 900 * MS, 1)
    late.push('a', 0, 2)  # reset 1 (b never spoke)
    late.push('b', 0, 3)
    late.push('b', 300 * MS, 4)
    late.push('b', 0, 5)  # b jumps first this time: reset 2, reported
    assert late.resets == 2 and late.take_reset().stream == 'b'


def test_a_stream_that_ran_ahead_once_and_came_back_keeps_the_others_frames():
    """One rgb stamp from another capture (2 s ahead), then the capture after it: rgb's time
    goes back, which resets, but the depth and ir of that capture (queued before rgb came
    back) still pair with it. (Approximate pairing cannot promise this: the stamp far ahead
    is its pivot and drops what is older, as before.)"""
    sync = ExactSynchronizer(STREAMS)
    base = 10**9
    assert len(feed(sync, [(s, base) for s in STREAMS])) == 1
    feed(sync, [('depth', base + PERIOD), ('ir', base + PERIOD), ('rgb', base + 2 * 10**9)])
    feed(sync, [('depth', base + 2 * PERIOD), ('ir', base + 2 * PERIOD)])
    (s,) = sync.push('rgb', base + 2 * PERIOD, ('rgb', base + 2 * PERIOD))
    assert s.stamps == dict.fromkeys(STREAMS, base + 2 * PERIOD)
    reset = sync.take_reset()
    assert reset is not None and reset.stream == 'rgb' and reset.cleared == 1  # rgb's outlier
    # every stream is on the new timeline: a loop later is one reset again, reported
    assert len(feed(sync, [(st, base + 30 * PERIOD) for st in STREAMS])) == 1
    feed(sync, [('ir', base)])
    assert sync.resets == 2 and sync.take_reset().stream == 'ir'
    feed(sync, [('depth', base), ('rgb', base)])
    assert sync.resets == 2 and sync.take_reset() is None and sync.emitted == 4


# ------------------------------------------------------------------------ configuration

def test_make_synchronizer():
    assert isinstance(make_synchronizer(STREAMS), ExactSynchronizer)
    approx = make_synchronizer(STREAMS, queue_size=5, slop_s=0.01)
    assert isinstance(approx, ApproximateSynchronizer)
    assert approx.slop_ns == 10 * MS and approx.queue_size == 5
    for bad in (-0.1, float('nan')):
        with pytest.raises(ConfigError, match='slop_s'):
            make_synchronizer(STREAMS, slop_s=bad)
        with pytest.raises(ConfigError, match='reset_after_s'):
            make_synchronizer(STREAMS, reset_after_s=bad)
    assert make_synchronizer(STREAMS).reset_after_ns == RESET_AFTER_NS
    assert make_synchronizer(STREAMS, slop_s=0.01, reset_after_s=0.5).reset_after_ns == 500 * MS


def test_bad_configuration_and_input():
    with pytest.raises(ConfigError, match='distinct'):
        ExactSynchronizer(['a', 'a'])
    with pytest.raises(ConfigError, match='distinct'):
        ExactSynchronizer([])
    with pytest.raises(ConfigError, match='queue_size'):
        ExactSynchronizer(['a'], queue_size=0)
    with pytest.raises(ConfigError, match='slop_ns'):
        ApproximateSynchronizer(['a'], slop_ns=-1)
    with pytest.raises(ConfigError, match='reset_after_ns'):
        ExactSynchronizer(['a'], reset_after_ns=-1)
    sync = ExactSynchronizer(['a', 'b'])
    with pytest.raises(ConfigError, match="got 'c'"):
        sync.push('c', 1, None)
    with pytest.raises(ConfigError, match='int nanoseconds'):
        sync.push('a', 1.5, None)
    with pytest.raises(ConfigError, match='int nanoseconds'):
        sync.push('a', -1, None)
