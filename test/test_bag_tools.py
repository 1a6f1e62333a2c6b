"""`stereofas bag info|repair`, crash-safe recording (a real recorder killed with SIGKILL), and
clear errors for corrupt bags. Recordings come from the synthetic camera in the test."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import read_bag_messages, wait_until
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from stereofas_ros.bag import (
    BagPlayback,
    BagWriter,
    ReplayClock,
    bag_info,
    check_bag,
    make_qos,
    parse_remaps,
    read_bag_summary,
    repair_bag,
    select_topics,
)
from stereofas_ros.contract import DIAGNOSTICS_TOPIC
from stereofas_ros.errors import BagError, ConfigError
from stereofas_ros.ros.launch import NodeProcess
from stereofas_ros.session import bag_session_info

TS = get_typestore(Stores.ROS2_KILTED)
IMAGE = 'sensor_msgs/msg/Image'
STRING = 'std_msgs/msg/String'
RGB = '/camera/rgb/image_raw'
NOTE = '/session/note'
T0 = 1_765_516_812_000_000_000
STREAM_TOPICS = tuple(f'/camera/{s}/{k}' for s in ('rgb', 'ir', 'speckle')
                      for k in ('image_raw', 'camera_info'))
ALL_TOPICS = (*STREAM_TOPICS, '/camera/extrinsics/ir_to_rgb')
META = {'subject_id': 'subj-7', 'attack_type': 'print', 'pai_id': 'A4-matte',
        'notes': 'bag tools test'}


# ------------------------------------------------------------------------------ helpers

def image_cdr(i: int, width: int = 320, height: int = 240) -> bytes:
    msg = TS.types[IMAGE](
        header=TS.types['std_msgs/msg/Header'](
            stamp=TS.types['builtin_interfaces/msg/Time'](sec=(T0 + i) // 10**9,
                                                          nanosec=(T0 + i) % 10**9),
            frame_id='camera_rgb_optical_frame'),
        height=height, width=width, encoding='rgb8', is_bigendian=0, step=width * 3,
        data=np.full(height * width * 3, i % 256, dtype=np.uint8))
    return bytes(TS.serialize_cdr(msg, IMAGE))


def string_cdr(text: str) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[STRING](data=text), STRING))


def header_stamp(raw: bytes) -> int:
    """header.stamp of a serialized (CDR, little endian) message that starts with a Header."""
    sec = int.from_bytes(raw[4:8], 'little', signed=True)
    return sec * 10**9 + int.from_bytes(raw[8:12], 'little')


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'stereofas_ros.cli', *args],
                          capture_output=True, text=True, timeout=timeout)


def tree_state(folder: Path) -> dict[str, tuple[str, int, int]]:
    """name -> (sha256, size, mtime_ns) of every file under ``folder``."""
    return {str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(),
                                         p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(folder.rglob('*')) if p.is_file()}


def mcap_counts(mcap: Path) -> dict[str, int]:
    """topic -> messages, read with the mcap library (CRCs checked)."""
    counts: dict[str, int] = {}
    with open(mcap, 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        for ch in reader.get_summary().channels.values():
            counts.setdefault(ch.topic, 0)
        for _, ch, _ in reader.iter_messages():
            counts[ch.topic] += 1
    return counts


def write_bag(path: Path, n: int = 12) -> list[tuple[str, int, bytes]]:
    """A session-like bag: a latched note, then n 320x240 images (several chunks)."""
    written = []
    with BagWriter(path, background=False) as bag:
        bag.add_topic(NOTE, STRING, [make_qos(durability='transient_local', depth=1)])
        bag.add_topic(RGB, IMAGE, [make_qos('best_effort')])
        bag.set_custom_data('stereofas.session', yaml.safe_dump(META))
        items = [(NOTE, T0 - 5, string_cdr('start'))]
        items += [(RGB, T0 + i * 33_333_333, image_cdr(i)) for i in range(n)]
        items += [(NOTE, T0 + n * 33_333_333, string_cdr('stop'))]
        for topic, ts, raw in items:
            bag.write(topic, ts, raw)
            written.append((topic, ts, raw))
    return written


def process_env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_HOME'] = str(tmp / 'ros_home')  # no calibration files from the user's home
    env['ROS_LOG_DIR'] = str(tmp / 'ros_logs')
    return env


def wait_for_recorder(probe, sessions: Path, topics=ALL_TOPICS, timeout: float = 30.0) -> bool:
    """The recorder has added every topic to its bag (its early metadata.yaml lists them) and
    subscribed to it (on top of the probe's own subscriptions)."""
    def ready() -> bool:
        metas = list(sessions.glob('*/bag/metadata.yaml'))
        try:
            info = yaml.safe_load(metas[0].read_text())['rosbag2_bagfile_information']
        except (IndexError, OSError, TypeError, KeyError, yaml.YAMLError):
            return False
        listed = {t['topic_metadata']['name'] for t in info['topics_with_message_count']}
        return listed >= set(topics) and all(
            any(i.node_name == 'session_recorder' for i in
                probe.get_subscriptions_info_by_topic(t)) for t in topics)
    return wait_until(ready, timeout)


def record_session(out_dir: Path, seconds: float, *, size=(320, 240, 320, 200)) -> Path:
    """Record ``seconds`` of the synthetic camera with real camera_driver and session_recorder
    processes (reliable QoS end to end: no drops); returns the bag folder."""
    import rclpy
    from rclpy.node import Node

    env = process_env(out_dir)
    rw, rh, iw, ih = size
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    probe = Node('record_probe', context=ctx)
    procs = []
    try:
        procs.append(NodeProcess('camera_driver', {
            'rgb.width': rw, 'rgb.height': rh, 'ir.width': iw, 'ir.height': ih,
            'qos.depth': 100},
            env=env, log=out_dir / 'camera_driver.log'))
        procs.append(NodeProcess('session_recorder', {
            'output_dir': str(out_dir / 'sessions'), 'autostart': True,
            'qos.reliability': 'reliable', 'qos.depth': 100, **META},
            env=env, log=out_dir / 'session_recorder.log'))
        assert wait_for_recorder(probe, out_dir / 'sessions'), \
            (out_dir / 'session_recorder.log').read_text()
        time.sleep(seconds)
        assert procs[1].stop(timeout=30) == 0
    finally:
        for p in reversed(procs):
            p.stop()
        probe.destroy_node()
        rclpy.shutdown(context=ctx)
    [bag] = list((out_dir / 'sessions').glob('*/bag'))
    return bag


@pytest.fixture(scope='module')
def session_bag(tmp_path_factory) -> Path:
    return record_session(tmp_path_factory.mktemp('session'), 3.0)


def make_broken_bags(root: Path) -> dict[str, tuple[Path, Path]]:
    """name -> (bag path to open, the file an error must name)."""
    good = root / 'good'
    write_bag(good)
    mcap = good / 'good.mcap'
    data = mcap.read_bytes()
    out: dict[str, tuple[Path, Path]] = {}

    truncated = root / 'truncated'
    shutil.copytree(good, truncated)
    (truncated / 'good.mcap').write_bytes(data[:len(data) // 2])
    out['truncated'] = (truncated, truncated / 'good.mcap')

    garbage = root / 'garbage'
    shutil.copytree(good, garbage)
    (garbage / 'good.mcap').write_bytes(np.random.default_rng(1).bytes(200_000))
    out['garbage'] = (garbage, garbage / 'good.mcap')

    no_meta = root / 'no_meta'
    shutil.copytree(good, no_meta)
    (no_meta / 'metadata.yaml').unlink()
    out['missing metadata.yaml'] = (no_meta, no_meta / 'metadata.yaml')

    empty = root / 'empty'
    empty.mkdir()
    out['empty folder'] = (empty, empty)

    bad_yaml = root / 'bad_yaml'
    shutil.copytree(good, bad_yaml)
    (bad_yaml / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, mapping')
    out['unparseable metadata.yaml'] = (bad_yaml, bad_yaml / 'metadata.yaml')

    foreign = root / 'foreign'
    shutil.copytree(good, foreign)
    (foreign / 'metadata.yaml').write_text('some_other_tool: {version: 1}\n')
    out['foreign metadata.yaml'] = (foreign, foreign / 'metadata.yaml')
    return out


# --------------------------------------------------------------------------- bag info

def test_bag_info_of_a_recorded_session(session_bag):
    summary = read_bag_summary(session_bag)
    proc = cli('bag', 'info', '--json', str(session_bag))
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info['message_count'] == summary['message_count'] > 0
    assert set(info['topics']) == {*ALL_TOPICS, DIAGNOSTICS_TOPIC}  # the recorder keeps it too
    for topic, t in info['topics'].items():
        assert t['count'] == summary['topics'][topic]['count'], topic
        assert t['type'] == summary['topics'][topic]['type']
    for topic in STREAM_TOPICS:
        t = info['topics'][topic]
        assert t['count'] >= 0.8 * 3.0 * 30, (topic, t['count'])
        assert 27.0 < t['rate_hz'] < 33.0, (topic, t['rate_hz'])  # the driver runs at 30 Hz
        assert t['dropped'] == 0 and not t['latched']
    ext = info['topics']['/camera/extrinsics/ir_to_rgb']
    assert ext['count'] == 1 and ext['latched'] and ext['rate_hz'] is None
    assert abs(info['duration_s'] - (summary['end_ns'] - summary['start_ns']) / 1e9) < 1e-6
    assert 2.5 < info['duration_s'] < 6.0
    assert info['session']['subject_id'] == 'subj-7'
    assert info['session']['attack_type'] == 'print'
    assert info['session_yaml'] == str(session_bag.parent / 'session.yaml')
    # The per-topic first/last times from the MCAP index are the messages' own.
    msgs = read_bag_messages(session_bag)
    for topic, t in info['topics'].items():
        stamps = [ts for ts, _ in msgs[topic]]
        assert (t['first_ns'], t['last_ns']) == (min(stamps), max(stamps))

    text = cli('bag', 'info', str(session_bag))
    assert text.returncode == 0, text.stderr
    rgb = info['topics'][RGB]
    row = next(line for line in text.stdout.splitlines() if line.startswith(RGB))
    assert row.split() == [RGB, IMAGE, str(rgb['count']), f'{rgb["rate_hz"]:.1f}', '0']
    row = next(line for line in text.stdout.splitlines() if 'extrinsics' in line)
    assert row.split()[2:] == ['1', '-', '0', '(latched)']
    assert 'subject_id: subj-7' in text.stdout and 'pai_id: A4-matte' in text.stdout
    assert f'duration:   {info["duration_s"]:.3f} s' in text.stdout


def test_bag_info_of_a_sqlite3_bag(tmp_path):
    path = tmp_path / 'sq'
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection(RGB, IMAGE, typestore=TS)
        for i in range(10):
            w.write(conn, T0 + i * 100_000_000, image_cdr(i, 8, 4))
    info = bag_info(path)
    assert info['storage'] == 'sqlite3'
    assert info['topics'][RGB]['count'] == 10
    assert info['topics'][RGB]['rate_hz'] == pytest.approx(10.0)
    assert info['duration_s'] == pytest.approx(0.9)


def test_bag_info_into_a_closed_pipe_ends_quietly(tmp_path):
    """`stereofas bag info BAG | head`: the reader closes the pipe before the output is
    written. Exit status 141 (as SIGPIPE gives `ls | head`), no BrokenPipeError traceback."""
    bag = tmp_path / 'bag'
    write_bag(bag, n=3)
    proc = subprocess.Popen([sys.executable, '-m', 'stereofas_ros.cli', 'bag', 'info', str(bag)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the CLI (still importing) writes a byte
    try:
        stderr = proc.stderr.read().decode()
        code = proc.wait(timeout=120)
    finally:
        proc.kill()
        proc.stderr.close()
    assert code == 141, stderr
    assert stderr == ''


# ------------------------------------------------------------------------------ repair

def test_repair_of_a_complete_bag_changes_nothing(tmp_path, session_bag):
    bag = tmp_path / 'copy' / 'bag'
    shutil.copytree(session_bag.parent, bag.parent)
    before = tree_state(bag.parent)
    proc = cli('bag', 'repair', str(bag))
    assert proc.returncode == 0, proc.stderr
    assert 'nothing to repair' in proc.stdout
    assert tree_state(bag.parent) == before
    small = tmp_path / 'small'
    write_bag(small)
    before = tree_state(small)
    report = repair_bag(small)
    assert report.action == 'none' and not report.changed and report.backups == ()
    assert tree_state(small) == before


def test_repair_recovers_every_complete_chunk_at_any_truncation_point(tmp_path):
    src = tmp_path / 'src'
    written = write_bag(src, n=16)
    data = (src / 'src.mcap').read_bytes()
    with open(src / 'src.mcap', 'rb') as f:  # where each chunk of the original ends
        summary = make_reader(f).get_summary()
        chunk_ends = sorted((c.chunk_start_offset + c.chunk_length, c.message_end_time)
                            for c in summary.chunk_indexes)
    assert len(chunk_ends) >= 4
    last_recovered = 0
    for cut in np.linspace(200, len(data) - 1, 23).astype(int):
        bag = tmp_path / f'cut{cut}'
        shutil.copytree(src, bag)
        (bag / 'src.mcap').write_bytes(data[:cut])
        with pytest.raises(BagError, match='stereofas bag repair'):
            check_bag(bag)
        report = repair_bag(bag)
        assert report.action == 'rebuilt', report.summary()
        assert (bag / 'src.mcap.orig').read_bytes() == data[:cut]  # never delete data
        got = read_bag_messages(bag)
        flat = sorted((ts, t, raw) for t, msgs in got.items() for ts, raw in msgs)
        want = sorted((ts, t, raw) for t, ts, raw in written)
        assert flat == want[:len(flat)], cut  # a prefix of what was written, byte for byte
        # Every message of a chunk that was complete before the cut is back.
        complete_until = max((end_t for end, end_t in chunk_ends if end <= cut), default=-1)
        assert all(ts in {m[0] for m in flat} for _, ts, _ in written if ts <= complete_until)
        assert len(flat) >= last_recovered  # cutting later never recovers less
        last_recovered = len(flat)
        counts = mcap_counts(bag / 'src.mcap')
        assert sum(counts.values()) == len(flat) == report.message_count
        meta = yaml.safe_load((bag / 'metadata.yaml').read_text())[
            'rosbag2_bagfile_information']
        assert meta['message_count'] == len(flat)
        assert yaml.safe_load(meta['custom_data']['stereofas.session']) == META
        assert repair_bag(bag).action == 'none'  # once repaired, it stays so
    assert last_recovered == len(written)  # the last cut is in the footer: nothing lost


def test_repair_refuses_a_bag_that_is_being_recorded(tmp_path):
    path = tmp_path / 'bag'
    bag = BagWriter(path)
    try:
        bag.add_topic(NOTE, STRING)
        bag.write(NOTE, T0, string_cdr('live'))
        for call in (repair_bag, check_bag, bag_info):
            with pytest.raises(BagError, match='being recorded right now'):
                call(path)
        assert sorted(p.name for p in path.iterdir()) == ['bag.mcap', 'metadata.yaml']
    finally:
        bag.close()
    assert repair_bag(path).action == 'none'


def _other_writer_mcap(path: Path, compression: str, chunked: bool) -> list[tuple[int, bytes]]:
    """An MCAP from the mcap library (CRCs, lz4/zstd chunks or none, schemas and channels at
    the top level, an attachment and a metadata record): not how rosbags writes."""
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    msgdef, _ = TS.generate_msgdef(STRING, ros_version=2)
    written = []
    with open(path, 'wb') as f:
        w = McapWriter(f, chunk_size=300, compression=getattr(CompressionType,
                                                               compression.upper()),
                       use_chunking=chunked, enable_data_crcs=True)
        w.start(profile='ros2', library='test')
        sid = w.register_schema(name=STRING, encoding='ros2msg', data=msgdef.encode())
        cid = w.register_channel(topic=NOTE, message_encoding='cdr', schema_id=sid)
        w.add_metadata('lab', {'room': '3.14'})
        for i in range(40):
            raw = string_cdr(f'note {i:02d} ' + 'x' * 30)
            w.add_message(cid, log_time=T0 + i * 10**7, data=raw, publish_time=T0 + i * 10**7,
                          sequence=i)
            written.append((T0 + i * 10**7, raw))
            if i == 20:
                w.add_attachment(T0, T0, 'calib.yaml', 'text/yaml', b'fx: 1\n')
        w.finish()
    return written


@pytest.mark.parametrize('compression,chunked', [('lz4', True), ('zstd', True),
                                                 ('none', False)])
def test_repair_of_mcap_files_from_other_writers(tmp_path, compression, chunked):
    src = tmp_path / 'src.mcap'
    written = _other_writer_mcap(src, compression, chunked)
    data = src.read_bytes()
    assert repair_bag(src).action == 'none'  # complete: untouched
    assert src.read_bytes() == data
    with open(src, 'rb') as f:
        summary = make_reader(f).get_summary()
        ends = sorted(c.chunk_start_offset + c.chunk_length for c in summary.chunk_indexes)
    cut = ends[len(ends) // 2] + 5 if chunked else len(data) * 2 // 3
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(data[:cut])
    report = repair_bag(bad)  # a bare .mcap file: no metadata.yaml to write
    assert report.action == 'rebuilt' and not (tmp_path / 'metadata.yaml').exists()
    with open(bad, 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        got = [(m.log_time, m.data) for _, _, m in reader.iter_messages()]
        assert [a.name for a in reader.iter_attachments()] == (
            ['calib.yaml'] if len(got) > 21 else [])
        assert {m.name: m.metadata for m in reader.iter_metadata()}['lab'] == {'room': '3.14'}
    assert 0 < len(got) < len(written) and got == written[:len(got)]
    with Reader(bad) as reader:  # rosbags reads the rebuilt file through its index
        assert [(ts, bytes(raw)) for _, ts, raw in reader.messages()] == got
        assert reader.message_count == len(got)


def test_repair_rebuilds_a_missing_metadata_yaml_only(tmp_path):
    bag = tmp_path / 'bag'
    write_bag(bag)
    expected = yaml.safe_load((bag / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']
    mcap_before = (bag / 'bag.mcap').read_bytes()
    (bag / 'metadata.yaml').unlink()
    report = repair_bag(bag)
    assert report.action == 'metadata'
    assert (bag / 'bag.mcap').read_bytes() == mcap_before
    assert not (bag / 'bag.mcap.orig').exists()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    for key in ('message_count', 'duration', 'starting_time', 'relative_file_paths',
                'custom_data', 'storage_identifier'):
        assert meta[key] == expected[key], key
    assert {t['topic_metadata']['name']: (t['message_count'],
                                          t['topic_metadata']['type_description_hash'])
            for t in meta['topics_with_message_count']} == {
        t['topic_metadata']['name']: (t['message_count'],
                                      t['topic_metadata']['type_description_hash'])
        for t in expected['topics_with_message_count']}
    assert read_bag_summary(bag)['message_count'] == expected['message_count']


def test_repair_of_a_sqlite3_bag_rebuilds_metadata(tmp_path):
    path = tmp_path / 'sq'
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection(RGB, IMAGE, typestore=TS)
        for i in range(5):
            w.write(conn, T0 + i, image_cdr(i, 8, 4))
    assert repair_bag(path).action == 'none'
    (path / 'metadata.yaml').unlink()
    report = repair_bag(path)
    assert report.action == 'metadata' and report.topics == {RGB: 5}
    with Reader(path) as reader:
        assert reader.message_count == 5 and reader.topics[RGB].msgtype == IMAGE


def test_writer_closes_chunks_of_slow_topics_on_time(tmp_path):
    """Deterministic clock: a slow topic's open chunk reaches the file once the interval
    has passed, and a crash copy taken then repairs with every message."""
    now = [0.0]
    path = tmp_path / 'bag'
    bag = BagWriter(path, clock=lambda: now[0], background=False, flush_interval_s=0.75)
    try:
        bag.add_topic(NOTE, STRING)
        bag.write(NOTE, T0, string_cdr('a'))
        now[0] = 0.5
        bag.write(NOTE, T0 + 1, string_cdr('b'))
        size = (path / 'bag.mcap').stat().st_size
        now[0] = 0.8
        bag.write(NOTE, T0 + 2, string_cdr('c'))  # 0.8 s since the last close: on disk now
        assert (path / 'bag.mcap').stat().st_size > size
        crash = tmp_path / 'crash'
        shutil.copytree(path, crash)
    finally:
        bag.close()
    assert repair_bag(crash).action == 'rebuilt'
    assert [raw for _, raw in read_bag_messages(crash)[NOTE]] == [string_cdr(t) for t in 'abc']


def test_writer_fsyncs_then_drops_what_is_on_disk_from_the_page_cache(tmp_path, monkeypatch):
    """A recording is not read back while it is written: after each periodic fsync its pages
    leave the page cache (a 10-minute session would otherwise fill it)."""
    calls = []
    real = os.posix_fadvise
    monkeypatch.setattr(os, 'fsync', lambda fd: calls.append(('fsync', fd)))
    monkeypatch.setattr(os, 'posix_fadvise', lambda fd, off, n, advice: (
        calls.append(('fadvise', fd, off, n, advice)), real(fd, off, n, advice)))
    path = tmp_path / 'bag'
    bag = BagWriter(path, fsync_interval_s=0.2)
    try:
        bag.add_topic(NOTE, STRING)
        bag.write(NOTE, T0, string_cdr('a'))
        assert wait_until(lambda: any(c[0] == 'fadvise' for c in calls), timeout=5.0)
    finally:
        bag.close()
    first = next(i for i, c in enumerate(calls) if c[0] == 'fadvise')
    assert calls[first - 1] == ('fsync', calls[first][1])  # synced first, then dropped
    assert calls[first][2:] == (0, 0, os.POSIX_FADV_DONTNEED)
    assert [raw for _, raw in read_bag_messages(path)[NOTE]] == [string_cdr('a')]


def test_writer_background_thread_keeps_a_crash_copy_complete(tmp_path):
    """Without further writes, the writer's thread puts the open chunk on disk within about
    FLUSH_INTERVAL_S and refreshes metadata.yaml (counts, custom data) for the repair."""
    path = tmp_path / 'bag'
    bag = BagWriter(path)
    try:
        meta = yaml.safe_load((path / 'metadata.yaml').read_text())  # written at once
        assert meta['rosbag2_bagfile_information']['storage_identifier'] == 'mcap'
        bag.set_custom_data('stereofas.session', 'subject_id: x\n')
        bag.add_topic(NOTE, STRING, [make_qos(durability='transient_local', depth=1)])
        for i in range(3):
            bag.write(NOTE, T0 + i, string_cdr(f'm{i}'))
        # The thread closes the open chunk and flushes it within FLUSH_INTERVAL_S: wait until
        # every message is in the file (a message record ends with its payload), then copy.
        payloads = [string_cdr(f'm{i}') for i in range(3)]
        assert wait_until(lambda: all(p in (path / 'bag.mcap').read_bytes() for p in payloads),
                          timeout=5.0)
        crash = tmp_path / 'crash'
        shutil.copytree(path, crash)
        assert wait_until(lambda: yaml.safe_load((path / 'metadata.yaml').read_text())[
            'rosbag2_bagfile_information']['message_count'] == 3, timeout=5.0)
    finally:
        bag.close()
    early = yaml.safe_load((crash / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert early['custom_data'] == {'stereofas.session': 'subject_id: x\n'}
    assert [t['topic_metadata']['name'] for t in early['topics_with_message_count']] == [NOTE]
    report = repair_bag(crash)
    assert report.topics == {NOTE: 3}
    got = read_bag_messages(crash)[NOTE]
    assert [raw for _, raw in got] == [string_cdr(f'm{i}') for i in range(3)]
    with BagPlayback(crash) as pb:
        assert pb.topics[NOTE].latched  # the offered QoS survived the crash
        assert pb.custom_data == {'stereofas.session': 'subject_id: x\n'}


def test_sigkill_of_a_recording_recorder_loses_at_most_the_last_second(tmp_path, ros_context,
                                                                       spinner):
    """A real session_recorder process records a real camera_driver process and is killed
    with SIGKILL mid-session; `stereofas bag repair` then gives a bag that rosbags and the
    mcap library read with every frame up to the last second before the kill.

    The frames are small (64x48) so that the 1 MiB chunk limit is not what puts data on disk
    every second: the writer's time-based chunk closes and flushes must."""
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    env = process_env(tmp_path)
    probe = spinner.add(Node('kill_probe', context=ros_context))
    seen: list[tuple[int, int]] = []  # (header stamp, receive time) of every rgb frame
    probe.create_subscription(
        __import__('sensor_msgs.msg', fromlist=['Image']).Image, RGB,
        lambda raw: seen.append((header_stamp(raw), time.time_ns())),
        QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE), raw=True)
    # A deep reliable history, so that neither the recorder nor the probe misses a frame.
    driver = NodeProcess('camera_driver', {'rgb.width': 64, 'rgb.height': 48,
                                           'ir.width': 64, 'ir.height': 40, 'qos.depth': 100},
                         env=env, log=tmp_path / 'camera_driver.log')
    recorder = None
    try:
        recorder = NodeProcess('session_recorder', {
            'output_dir': str(tmp_path / 'sessions'), 'autostart': True,
            'qos.reliability': 'reliable', 'qos.depth': 100, **META},
            env=env, log=tmp_path / 'session_recorder.log')
        assert wait_for_recorder(probe, tmp_path / 'sessions'), \
            (tmp_path / 'session_recorder.log').read_text()
        assert wait_until(lambda: len(seen) >= 5, timeout=20.0)  # the reference, too
        time.sleep(4.0)
        assert recorder.running()
        kill_ns = time.time_ns()
        os.kill(recorder.proc.pid, signal.SIGKILL)
        recorder.proc.wait(10)
        assert recorder.proc.returncode == -signal.SIGKILL
        time.sleep(0.3)
    finally:
        if recorder is not None:
            recorder.kill()
        driver.stop()
    [bag] = list((tmp_path / 'sessions').glob('*/bag'))
    mcap = bag / 'bag.mcap'
    crashed = mcap.read_bytes()
    assert (bag / 'metadata.yaml').is_file()  # written while recording
    with pytest.raises(Exception):  # noqa: B017 - rosbags' own error: the file has no footer
        with Reader(bag) as reader:
            list(reader.messages())
    proc = cli('bag', 'info', str(bag))
    assert proc.returncode == 2 and 'bag repair' in proc.stderr and str(mcap) in proc.stderr
    assert 'Traceback' not in proc.stderr

    proc = cli('bag', 'repair', str(bag))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'rebuilt bag.mcap' in proc.stdout, proc.stdout
    assert (bag / 'bag.mcap.orig').read_bytes() == crashed  # the original is kept as it was

    msgs = read_bag_messages(bag)
    assert set(msgs) == {*ALL_TOPICS, DIAGNOSTICS_TOPIC}
    ext = msgs['/camera/extrinsics/ir_to_rgb']
    assert len(ext) == 1, [(ts, header_stamp(raw)) for ts, raw in ext]
    losses = {}
    for topic in STREAM_TOPICS:
        assert msgs[topic], topic
        last_log = max(ts for ts, _ in msgs[topic])
        losses[topic] = (kill_ns - last_log) / 1e9
        assert losses[topic] < 1.0, (topic, losses[topic])
    print(f'\nSIGKILL: data lost before the kill (s): {losses}')
    # No gaps: every frame the driver published between the first recorded one and the
    # kill is in the bag, up to the frames of the last second.
    # (The recorder subscribes to the streams one after the other: start where all are.)
    streams = {s: [header_stamp(raw) for _, raw in msgs[f'/camera/{s}/image_raw']]
               for s in ('rgb', 'ir', 'speckle')}
    assert all(v == sorted(v) for v in streams.values())
    first = max(v[0] for v in streams.values())
    published = [s for s, rx in seen if first <= s and rx <= kill_ns - 1_000_000_000]
    assert len(published) > 60
    for s, recorded in streams.items():  # one capture: the same stamp on rgb, ir, speckle
        assert set(published) <= set(recorded), s
    # The mcap library reads the same messages (CRCs checked) and decodes them.
    counts = mcap_counts(mcap)
    assert counts == {t: len(v) for t, v in msgs.items()}
    with open(mcap, 'rb') as f:
        _, _, _, img = next(make_reader(f, decoder_factories=[DecoderFactory()])
                            .iter_decoded_messages(topics=[RGB]))
    assert (img.width, img.height, img.encoding) == (64, 48, 'rgb8')
    # metadata.yaml has the real counts and the session metadata written while recording.
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']} == counts
    assert yaml.safe_load(meta['custom_data']['stereofas.session'])['subject_id'] == 'subj-7'
    info = bag_session_info(bag)
    assert info['session']['attack_type'] == 'print'
    assert 27.0 < info['topics'][RGB]['rate_hz'] < 33.0


# ------------------------------------------------------------------- corrupt bags: errors

@pytest.fixture(scope='module')
def broken_bags(tmp_path_factory):
    return make_broken_bags(tmp_path_factory.mktemp('broken'))


@pytest.mark.parametrize('case', ['truncated', 'garbage', 'missing metadata.yaml',
                                  'empty folder', 'unparseable metadata.yaml',
                                  'foreign metadata.yaml'])
def test_bag_info_names_the_file_and_the_problem(broken_bags, case):
    bag, culprit = broken_bags[case]
    proc = cli('bag', 'info', str(bag))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stdout == ''
    assert 'Traceback' not in proc.stderr
    assert proc.stderr.startswith('stereofas bag: error: ')
    assert str(culprit) in proc.stderr
    expected = {'truncated': 'no MCAP footer', 'garbage': 'not an MCAP file',
                'missing metadata.yaml': 'missing', 'empty folder': 'got neither',
                'unparseable metadata.yaml': 'not valid YAML',
                'foreign metadata.yaml': 'expected a rosbag2_bagfile_information mapping'}
    assert expected[case] in proc.stderr
    with pytest.raises(BagError, match=str(culprit)):
        bag_info(bag)


def test_bag_repair_of_broken_bags(broken_bags, tmp_path):
    for case, expect_rc in (('garbage', 2), ('empty folder', 2), ('truncated', 0),
                            ('missing metadata.yaml', 0), ('unparseable metadata.yaml', 0)):
        src, culprit = broken_bags[case]
        bag = tmp_path / src.name
        shutil.copytree(src, bag)
        proc = cli('bag', 'repair', str(bag))
        assert proc.returncode == expect_rc, (case, proc.stdout, proc.stderr)
        assert 'Traceback' not in proc.stderr
        if expect_rc:
            assert str(bag) in proc.stderr, (case, proc.stderr)
        else:
            assert read_bag_summary(bag)['message_count'] > 0, case


# ------------------------------------------------------------------- replay helpers (core)

def test_replay_clock_rate_pause_resume():
    now = [100.0]
    clk = ReplayClock(T0, rate=2.0, clock=lambda: now[0])
    assert clk.delay(T0 + 1_000_000_000) == pytest.approx(0.5)
    now[0] += 0.25
    assert clk.bag_now() == T0 + 500_000_000
    assert clk.pause() and not clk.pause()
    assert clk.delay(T0 + 10**9) is None
    now[0] += 5.0  # paused: bag time stands still
    assert clk.bag_now() == T0 + 500_000_000
    assert clk.resume() and not clk.resume()
    assert clk.delay(T0 + 10**9) == pytest.approx(0.25)
    clk.set_rate(0.5)
    assert clk.delay(T0 + 10**9) == pytest.approx(1.0)
    clk.restart(T0)
    assert clk.bag_now() == T0
    for bad in (0, -1.0, float('nan'), float('inf'), True):
        with pytest.raises(ConfigError, match='rate'):
            ReplayClock(T0, rate=bad)


def test_topic_selection_and_remaps():
    topics = ['/camera/rgb/image_raw', '/camera/rgb/camera_info', '/camera/ir/image_raw']
    assert select_topics(topics, ['all']) == sorted(topics)
    assert select_topics(topics, ['']) == sorted(topics)
    assert select_topics(topics, []) == sorted(topics)
    assert select_topics(topics, ['/camera/rgb/*']) == ['/camera/rgb/camera_info',
                                                        '/camera/rgb/image_raw']
    assert select_topics(topics, ['/camera/ir/image_raw']) == ['/camera/ir/image_raw']
    # a recorded /diagnostics is replayed only when named (old statuses would mix with live)
    assert select_topics([*topics, DIAGNOSTICS_TOPIC], ['all']) == sorted(topics)
    assert select_topics([*topics, DIAGNOSTICS_TOPIC], ['/diag*']) == [DIAGNOSTICS_TOPIC]
    with pytest.raises(ConfigError, match='/nope'):
        select_topics(topics, ['/nope'])
    assert parse_remaps(['', '/a:=/b', 'c := d']) == {'/a': '/b', 'c': 'd'}
    for bad in (['/a'], ['/a:='], [':=/b'], ['/a:=/b', '/a:=/c'], ['/a b:=/c']):
        with pytest.raises(ConfigError):
            parse_remaps(bad)
