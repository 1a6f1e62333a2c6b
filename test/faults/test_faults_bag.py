"""Fault injection, bags: flipped bytes and cut-off files. A chunk that fails its CRC is
reported and skipped by every reader (info --verify, process/export/preview, replay), never
passed on as data; repair drops it and keeps everything complete; a hypothesis property test
cuts and corrupts a bag of known messages at random places."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stereofas_ros.bag import BagPlayback, BagWriter, repair_bag, verify_bag
from stereofas_ros.bag.mcapverify import read_index
from stereofas_ros.cli import main
from stereofas_ros.errors import BagError
from stereofas_ros.offline import record_synthetic_session

TOPIC = '/t'
N = 120
CHUNK_HEAD = 9 + 8 + 8 + 8 + 4 + 4 + 8  # framing, times, size, crc, compression '', length


def _message(i: int) -> bytes:
    """A std_msgs/String in CDR of ~20 kB whose text names its index."""
    text = (f'<{i:05d}>' * 2800).encode()
    return bytes([0, 1, 0, 0]) + (len(text) + 1).to_bytes(4, 'little') + text + b'\x00'


@pytest.fixture(scope='module')
def known_bag(tmp_path_factory) -> tuple[Path, dict[int, tuple[int, bytes]]]:
    """A bag of N known messages in several 1 MiB chunks; index -> (log time, bytes)."""
    path = tmp_path_factory.mktemp('known') / 'bag'
    truth = {}
    with BagWriter(path, background=False, flush_interval_s=1e9) as bag:
        bag.add_topic(TOPIC, 'std_msgs/msg/String')
        for i in range(N):
            truth[i] = (1_000_000_000 + i * 10_000_000, _message(i))
            bag.write(TOPIC, *truth[i])
    return path, truth


def _chunks(mcap: Path) -> list[tuple[int, int]]:
    index = read_index(mcap)
    assert index is not None
    return [(c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in index.chunks]


def _ids_in(data: bytes, start: int, end: int) -> set[int]:
    """Message indexes whose text lies in data[start:end]."""
    return {i for i in range(N) if data.find(f'<{i:05d}><{i:05d}>'.encode(), start, end) >= 0}


def _read_all(path: Path) -> tuple[list[tuple[str, int, bytes]], list[str]]:
    with BagPlayback(path) as bag:
        return list(bag.messages()), list(bag.problems)


def test_known_bag_has_crcs_and_several_chunks(known_bag):
    path, truth = known_bag
    (v,) = verify_bag(path)
    assert v.ok and v.chunks >= 2 and v.chunks_without_crc == 0 and v.summary_crc == 'ok'
    msgs, problems = _read_all(path)
    assert problems == [] and [(t, d) for _, t, d in msgs] == [truth[i] for i in range(N)]


def _flip(path: Path, pos: int) -> None:
    with open(path, 'r+b') as f:
        f.seek(pos)
        b = f.read(1)
        f.seek(pos)
        f.write(bytes([b[0] ^ 0x5A]))


def test_corrupt_chunk_reported_skipped_and_dropped_by_repair(known_bag, tmp_path, capsys):
    src, truth = known_bag
    path = tmp_path / 'bag'
    shutil.copytree(src, path)
    mcap = next(path.glob('*.mcap'))
    start, end = _chunks(mcap)[1]
    data = mcap.read_bytes()
    lost = _ids_in(data, start + CHUNK_HEAD, end)
    _flip(mcap, (start + CHUNK_HEAD + end) // 2)
    # info --verify: exit 1 and the chunk named
    assert main(['bag', 'info', str(path), '--verify']) == 1
    out = capsys.readouterr().out
    assert f'chunk at byte {start}' in out and 'CRC mismatch' in out
    # a reader skips the chunk, says so, and hands out only intact messages
    msgs, problems = _read_all(path)
    assert len(problems) == 1 and 'CRC mismatch; skipped' in problems[0]
    got = {d for _, _, d in msgs}
    assert got == {truth[i][1] for i in range(N) if i not in lost}
    # repair rebuilds without it; the result verifies
    report = repair_bag(path)
    assert report.action == 'rebuilt' and any('CRC mismatch' in n for n in report.notes)
    assert verify_bag(path)[0].ok
    msgs, problems = _read_all(path)
    assert problems == [] and {d for _, _, d in msgs} == got


@pytest.fixture(scope='module')
def session(tmp_path_factory) -> Path:
    return record_synthetic_session(tmp_path_factory.mktemp('faults') / 'session', 8)


@pytest.mark.parametrize('command', ['export', 'process', 'preview'])
def test_offline_tools_skip_a_corrupt_chunk(session, tmp_path, capsys, command):
    folder = tmp_path / 's'
    shutil.copytree(session.parent, folder)
    bag = folder / session.name
    mcap = next(bag.glob('*.mcap'))
    # a chunk of images: in the middle; for preview, of the first frame (it stops at one)
    start, end = _chunks(mcap)[1 if command == 'preview' else 3]
    _flip(mcap, (start + CHUNK_HEAD + end) // 2)
    out = tmp_path / ('out.png' if command == 'preview' else 'out')
    argv = {'export': ['export', str(bag), str(out), '--jobs', '1'],
            'process': ['process', str(bag), str(out / 'bag'), '--jobs', '1'],
            'preview': ['preview', str(bag), str(out)]}[command]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 0, err
    assert f'warning: {mcap}: chunk at byte {start}' in err and 'CRC mismatch; skipped' in err
    if command == 'export':
        frames = sorted((out / 'rgb').iterdir())
        assert 0 < len(frames) < 8  # the frames of the skipped chunk are not there
        img = cv2.imread(str(frames[0]))
        assert img is not None and np.isfinite(img).all()


def test_replay_reads_past_a_corrupt_chunk(session, tmp_path):
    folder = tmp_path / 's'
    shutil.copytree(session.parent, folder)
    bag = folder / session.name
    mcap = next(bag.glob('*.mcap'))
    with BagPlayback(bag) as playback:
        want = list(playback.messages())
    start, end = _chunks(mcap)[2]
    _flip(mcap, (start + CHUNK_HEAD + end) // 2)
    logged = []
    with BagPlayback(bag, on_problem=logged.append) as playback:  # what bag_replay does
        got = list(playback.messages())
    assert len(logged) == 1 and f'chunk at byte {start}' in logged[0]
    assert 0 < len(got) < len(want) and set(got) < set(want)


# -- the property: repair never crashes, never loses a complete message, never passes a
#    corrupt one --------------------------------------------------------------------------

@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.floats(0.0, 1.0), flip=st.one_of(st.none(), st.floats(0.0, 1.0)))
def test_repair_property(known_bag, tmp_path_factory, cut, flip):
    src, truth = known_bag
    path = tmp_path_factory.mktemp('prop') / 'bag'
    shutil.copytree(src, path)
    mcap = next(path.glob('*.mcap'))
    data = mcap.read_bytes()
    chunks = _chunks(mcap)
    size = int(8 + cut * (len(data) - 8))
    complete = [c for c in chunks if c[1] <= size]
    corrupt_ids: set[int] = set()
    # A byte of a complete chunk's records. Not the first chunk of a cut-off file: it holds
    # the schema and channel records (rosbags writes them there), which only the summary
    # repeats, so a corrupt one there leaves later messages without a channel (README).
    flippable = complete if size == len(data) else complete[1:]
    if flip is not None and flippable:
        start, end = flippable[int(flip * len(flippable)) % len(flippable)]
        pos = start + CHUNK_HEAD + int(flip * (end - start - CHUNK_HEAD - 1))
        corrupt_ids = _ids_in(data, start + CHUNK_HEAD, end)
        _flip(mcap, pos)
    with open(mcap, 'r+b') as f:
        f.truncate(size)
    try:
        repair_bag(path)
    except BagError as exc:  # nothing to rebuild from: one clear error, never a crash
        assert size < chunks[0][0] + 64 or 'nothing to rebuild' in str(exc), str(exc)
        return
    msgs, problems = _read_all(path)
    originals = {truth[i] for i in range(N)}
    got = [(t, d) for _, t, d in msgs]
    assert set(got) <= originals  # never a changed message
    must = {truth[i] for c in complete for i in _ids_in(data, c[0] + CHUNK_HEAD, c[1])
            if i not in corrupt_ids}
    assert must <= set(got)  # never a lost complete one
    assert not {truth[i] for i in corrupt_ids} & set(got)  # never the corrupt chunk
