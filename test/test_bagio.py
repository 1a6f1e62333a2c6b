"""Bag writer (rosbag2 v9 + MCAP) round trips, permissions, drop counting, bag summary."""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from stereofas_ros.bag import (
    SEQUENCE_NUMBER_UNSUPPORTED,
    BagWriter,
    SequenceTracker,
    make_qos,
    read_bag_summary,
)
from stereofas_ros.errors import BagError

TS = get_typestore(Stores.ROS2_KILTED)
IMAGE = 'sensor_msgs/msg/Image'
STRING = 'std_msgs/msg/String'
RGB = '/camera/rgb/image_raw'
NOTE = '/session/note'
T0 = 1_765_516_812_000_000_000  # ns since epoch


def image_cdr(i: int, width: int = 640, height: int = 480) -> bytes:
    Image = TS.types[IMAGE]
    Header = TS.types['std_msgs/msg/Header']
    Time = TS.types['builtin_interfaces/msg/Time']
    stamp = T0 + i * 33_333_333
    data = np.full(height * width * 3, i % 256, dtype=np.uint8)
    data[:4] = [1, 2, 3, 4]
    msg = Image(header=Header(stamp=Time(sec=stamp // 10**9, nanosec=stamp % 10**9),
                              frame_id='camera_rgb_optical_frame'),
                height=height, width=width, encoding='rgb8', is_bigendian=0,
                step=width * 3, data=data)
    return bytes(TS.serialize_cdr(msg, IMAGE))


def string_cdr(text: str) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[STRING](data=text), STRING))


def mode_of(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def loose_umask():
    old = os.umask(0o000)
    try:
        yield
    finally:
        os.umask(old)


N = 6


@pytest.fixture
def written_bag(tmp_path):
    """A bag with N 640x480 rgb8 images (more than one MCAP chunk) and two strings."""
    path = tmp_path / 'session' / 'bag'
    path.parent.mkdir()
    images = [image_cdr(i) for i in range(N)]
    strings = [string_cdr('start'), string_cdr('stop ✓')]
    with BagWriter(path) as bag:
        bag.add_topic(RGB, IMAGE, [make_qos('best_effort')])
        bag.add_topic(NOTE, STRING, [make_qos(durability='transient_local', depth=1)])
        bag.write(NOTE, T0 - 1, strings[0])
        for i, raw in enumerate(images):
            bag.write(RGB, T0 + i * 33_333_333, raw)
        bag.write(NOTE, T0 + N * 33_333_333, strings[1])
        bag.set_custom_data('stereofas.session', '{"subject_id": "s1"}')
        bag.set_custom_data('stereofas.attack_type', 'print')
        assert bag.counts == {RGB: N, NOTE: 2}
        stats = bag.stats
        assert stats[RGB].first_ns == T0
        assert stats[RGB].last_ns == T0 + (N - 1) * 33_333_333
        assert bag.start_ns == T0 - 1
        assert bag.end_ns == T0 + N * 33_333_333
    return path, images, strings


# ------------------------------------------------------------------------------- writer

def test_rosbags_reads_back_exact_payloads_and_metadata(written_bag):
    path, images, strings = written_bag
    assert sorted(p.name for p in path.iterdir()) == ['bag.mcap', 'metadata.yaml']
    with Reader(path) as reader:
        assert reader.message_count == N + 2
        topics = reader.topics
        assert topics[RGB].msgtype == IMAGE and topics[RGB].msgcount == N
        assert topics[NOTE].msgtype == STRING and topics[NOTE].msgcount == 2
        got = {RGB: [], NOTE: []}
        stamps = []
        for conn, ts, raw in reader.messages():
            got[conn.topic].append(bytes(raw))
            stamps.append(ts)
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert got[RGB] == images
    assert got[NOTE] == strings
    assert stamps == sorted(stamps) and stamps[0] == T0 - 1
    assert qos[RGB][0].reliability.name == 'BEST_EFFORT'
    assert qos[NOTE][0].durability.name == 'TRANSIENT_LOCAL'
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    assert meta['custom_data'] == {'stereofas.session': '{"subject_id": "s1"}',
                                   'stereofas.attack_type': 'print'}
    hashes = {t['topic_metadata']['name']: t['topic_metadata']['type_description_hash']
              for t in meta['topics_with_message_count']}
    assert hashes[RGB] == TS.hash_rihs01(IMAGE)
    assert hashes[RGB].startswith('RIHS01_')


def test_anyreader_deserializes_with_the_stored_definitions(written_bag):
    path, _, _ = written_bag
    with AnyReader([path]) as reader:  # types come from the bag, not a default typestore
        conns = [c for c in reader.connections if c.topic == RGB]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
    assert [m.width for m in msgs] == [640] * N
    assert msgs[3].encoding == 'rgb8'
    assert msgs[3].data[4] == 3 and list(msgs[3].data[:4]) == [1, 2, 3, 4]
    assert msgs[0].header.frame_id == 'camera_rgb_optical_frame'


def test_mcap_library_reads_and_decodes(written_bag):
    path, images, strings = written_bag
    with open(path / 'bag.mcap', 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics.message_count == N + 2
        assert summary.statistics.chunk_count >= 2  # ~0.9 MB frames close chunks often
        raw = {RGB: [], NOTE: []}
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == 'ros2msg'
            assert channel.message_encoding == 'cdr'
            raw[channel.topic].append(message.data)
        assert raw[RGB] == images and raw[NOTE] == strings
        decoded = list(reader.iter_decoded_messages(topics=[RGB]))
        assert len(decoded) == N
        _, channel, message, img = decoded[2]
        assert (img.width, img.height, img.encoding, img.step) == (640, 480, 'rgb8', 1920)
        assert message.log_time == T0 + 2 * 33_333_333
        assert bytes(img.data[:5]) == bytes([1, 2, 3, 4, 2])
        notes = [m.data for *_, m in reader.iter_decoded_messages(topics=[NOTE])]
        assert notes == ['start', 'stop ✓']
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert 'stereofas.session' in meta['rosbag2']['serialized_metadata']


def test_bag_is_private_even_with_a_loose_umask(tmp_path, loose_umask):
    path = tmp_path / 'bag'
    with BagWriter(path) as bag:
        bag.add_topic(RGB, IMAGE)
        assert mode_of(path) == 0o700  # private while recording, too
        assert mode_of(path / 'bag.mcap') == 0o600
        bag.write(RGB, T0, image_cdr(0, 8, 4))
    assert mode_of(path) == 0o700
    files = list(path.iterdir())
    assert len(files) == 2
    for f in files:
        assert mode_of(f) == 0o600, f


def test_close_is_idempotent_and_writes_after_close_fail(tmp_path):
    bag = BagWriter(tmp_path / 'bag')
    bag.add_topic(NOTE, STRING)
    bag.write(NOTE, T0, string_cdr('x'))
    bag.close()
    bag.close()
    assert bag.closed
    with pytest.raises(BagError, match='closed'):
        bag.write(NOTE, T0 + 1, string_cdr('y'))
    assert read_bag_summary(tmp_path / 'bag')['message_count'] == 1


def test_context_manager_finishes_the_bag_on_an_error(tmp_path):
    path = tmp_path / 'bag'
    with pytest.raises(RuntimeError), BagWriter(path) as bag:
        bag.add_topic(NOTE, STRING)
        bag.write(NOTE, T0, string_cdr('before the crash'))
        raise RuntimeError('node failed')
    with Reader(path) as reader:
        assert [bytes(r) for _, _, r in reader.messages()] == [string_cdr('before the crash')]


def test_writer_errors(tmp_path):
    path = tmp_path / 'bag'
    path.mkdir()
    with pytest.raises(BagError, match='existing'):
        BagWriter(path)
    with BagWriter(tmp_path / 'bag2') as bag:
        with pytest.raises(BagError, match='unknown my_pkg/msg/Thing'):
            bag.add_topic('/x', 'my_pkg/msg/Thing')
        with pytest.raises(BagError, match='pkg/msg/Name'):
            bag.add_topic('/x', 'Image')
        bag.add_topic(NOTE, STRING)
        with pytest.raises(BagError, match='once'):
            bag.add_topic(NOTE, STRING)
        with pytest.raises(BagError, match='add_topic'):
            bag.write('/never_added', T0, b'\x00\x01\x00\x00')
        with pytest.raises(BagError, match='timestamp'):
            bag.write(NOTE, -1, string_cdr('x'))
        with pytest.raises(BagError, match='timestamp'):
            bag.write(NOTE, 1.5, string_cdr('x'))  # type: ignore[arg-type]
        with pytest.raises(BagError, match='bytes'):
            bag.write(NOTE, T0, 'not bytes')  # type: ignore[arg-type]
        with pytest.raises(BagError, match='string'):
            bag.set_custom_data('k', 3)  # type: ignore[arg-type]
        assert bag.counts == {NOTE: 0}


@pytest.mark.parametrize('error', [OSError(28, 'No space left on device'), KeyboardInterrupt])
def test_a_write_that_fails_after_the_file_took_the_message_keeps_the_counts_true(
        tmp_path, error):
    """rosbags stores the message, then closes a full chunk, then counts it: an error (or a
    signal) in between must not leave metadata.yaml one message short of the MCAP."""
    path = tmp_path / 'bag'
    bag = BagWriter(path, background=False)
    bag.add_topic(RGB, IMAGE)
    storage = bag._writer.storage
    real_close_chunk = storage.close_chunk
    failed = []

    def failing_close_chunk():
        if not failed:
            failed.append(True)
            raise error
        real_close_chunk()

    storage.close_chunk = failing_close_chunk
    written = 0
    with pytest.raises(BagError if isinstance(error, OSError) else KeyboardInterrupt):
        for i in range(10):  # a 640x480 rgb8 image is 0.9 MB: the second fills the chunk
            written += 1
            bag.write(RGB, T0 + i, image_cdr(i))
    assert failed and bag.counts == {RGB: written}  # the failed write's message is in the file
    bag.write(RGB, T0 + 50, image_cdr(50))
    bag.close()
    meta = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['topics_with_message_count'][0]['message_count'] == written + 1
    assert meta['message_count'] == written + 1
    with Reader(path) as reader:
        assert reader.message_count == written + 1 == len(list(reader.messages()))


def test_explicit_msgdef_for_a_type_the_typestore_lacks(tmp_path):
    msgdef = 'uint32 frame\nstring label\n'
    path = tmp_path / 'bag'
    with BagWriter(path) as bag:
        bag.add_topic('/custom', 'my_pkg/msg/Label', msgdef=msgdef)
        raw = b'\x00\x01\x00\x00' + (7).to_bytes(4, 'little') + (3).to_bytes(4, 'little') \
            + b'ab\x00'
        bag.write('/custom', T0, raw)
    with AnyReader([path]) as reader:
        [(conn, _, data)] = list(reader.messages())
        msg = reader.deserialize(data, conn.msgtype)
        assert conn.digest.startswith('RIHS01_')
    assert (msg.frame, msg.label) == (7, 'ab')
    with BagWriter(tmp_path / 'bag2') as bag, pytest.raises(BagError, match='definition'):
        bag.add_topic('/bad', 'my_pkg/msg/Bad', msgdef='this is not ! a msg')


def test_hashes_match_the_installed_ros_interfaces():
    share = Path(sys.prefix) / 'share'
    checked = 0
    for msgtype in (IMAGE, STRING, 'sensor_msgs/msg/CameraInfo'):
        pkg, _, name = msgtype.split('/')
        f = share / pkg / 'msg' / f'{name}.json'
        if not f.is_file():
            continue
        hashes = {h['type_name']: h['hash_string']
                  for h in json.loads(f.read_text())['type_hashes']}
        assert TS.hash_rihs01(msgtype) == hashes[msgtype]
        checked += 1
    if not checked:
        pytest.skip('no ROS interface JSON in this environment')


def test_flush_after_interval_puts_closed_chunks_on_disk(tmp_path):
    now = [0.0]
    path = tmp_path / 'bag'
    bag = BagWriter(path, clock=lambda: now[0])
    try:
        bag.add_topic(RGB, IMAGE)
        bag.add_topic(NOTE, STRING)
        frame = image_cdr(0)
        bag.write(RGB, T0, frame)
        bag.write(RGB, T0 + 1, frame)  # > 1 MiB: rosbags closes the chunk
        bio = bag._writer.storage.bio  # the MCAP file object rosbags writes to
        size_before = (path / 'bag.mcap').stat().st_size
        assert size_before > 2 * len(frame)  # the big chunk went straight through
        assert size_before < bio.tell()  # its small message index is still buffered
        now[0] = 0.5
        bag.write(NOTE, T0 + 2, string_cdr('a'))  # within the interval: no flush
        assert (path / 'bag.mcap').stat().st_size == size_before
        now[0] = 1.5
        bag.write(NOTE, T0 + 3, string_cdr('b'))  # interval passed: flushed
        assert (path / 'bag.mcap').stat().st_size == bio.tell()
    finally:
        bag.close()


# ------------------------------------------------------------------------------ summary

def test_read_bag_summary(written_bag):
    path, _, _ = written_bag
    s = read_bag_summary(path)
    assert s['message_count'] == N + 2
    assert s['topics'] == {NOTE: {'type': STRING, 'count': 2}, RGB: {'type': IMAGE, 'count': N}}
    assert s['start_ns'] == T0 - 1
    assert s['end_ns'] == T0 + N * 33_333_333
    assert s['duration_ns'] == s['end_ns'] - s['start_ns']
    assert s['custom_data']['stereofas.attack_type'] == 'print'
    assert read_bag_summary(path / 'bag.mcap')['message_count'] == N + 2


def test_read_bag_summary_empty_bag(tmp_path):
    with BagWriter(tmp_path / 'bag') as bag:
        bag.add_topic(NOTE, STRING)
    s = read_bag_summary(tmp_path / 'bag')
    assert s['message_count'] == 0 and s['start_ns'] is None
    assert s['topics'] == {NOTE: {'type': STRING, 'count': 0}}


def test_read_bag_summary_missing_and_corrupt(written_bag, tmp_path):
    missing = tmp_path / 'nope'
    with pytest.raises(BagError, match='nope'):
        read_bag_summary(missing)
    path, _, _ = written_bag
    mcap = path / 'bag.mcap'
    os.chmod(mcap, 0o600)
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])  # a truncated file: footer gone
    with pytest.raises(BagError, match='bag'):
        read_bag_summary(path)
    (path / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, mapping')
    with pytest.raises(BagError, match=str(path)):
        read_bag_summary(path)
    no_meta = tmp_path / 'no_meta'
    no_meta.mkdir()
    with pytest.raises(BagError, match='no_meta'):
        read_bag_summary(no_meta)


# ---------------------------------------------------------------------- SequenceTracker

def test_sequence_tracker_in_order_and_gaps():
    t = SequenceTracker()
    for seq in (1, 2, 3):
        assert t.observe(RGB, b'gid-a', seq) == 0
    assert t.observe(RGB, b'gid-a', 7) == 3  # 4, 5, 6 lost
    assert t.observe(RGB, b'gid-a', 8) == 0
    assert t.observe(RGB, b'gid-a', 10) == 1
    assert t.received(RGB) == 6
    assert t.dropped(RGB) == 4
    assert t.summary() == {RGB: {'received': 6, 'dropped': 4}}


def test_sequence_tracker_first_message_counts_no_drops():
    t = SequenceTracker()
    t.observe(RGB, 'p', 1000)  # joined late: earlier messages are not "dropped"
    assert t.dropped(RGB) == 0 and t.received(RGB) == 1


def test_sequence_tracker_two_publishers_on_one_topic():
    t = SequenceTracker()
    # interleaved: each publisher counts on its own, so this has no drops
    for a, b in zip(range(1, 6), range(100, 105), strict=True):
        t.observe(RGB, b'gid-a', a)
        t.observe(RGB, b'gid-b', b)
    assert t.dropped(RGB) == 0
    t.observe(RGB, b'gid-b', 107)  # b lost 105 and 106
    t.observe(RGB, b'gid-a', 6)
    assert t.dropped(RGB) == 2 and t.received(RGB) == 12


def test_sequence_tracker_restart_resets_without_counting():
    t = SequenceTracker()
    for seq in (1, 2, 3, 50):
        t.observe(RGB, 'p', seq)
    assert t.dropped(RGB) == 46
    assert t.observe(RGB, 'p', 1) == 0  # publisher restarted
    assert t.observe(RGB, 'p', 2) == 0
    assert t.observe(RGB, 'p', 5) == 2  # counting continues from the restart
    assert t.dropped(RGB) == 48


def test_sequence_tracker_none_and_unsupported_only_count_received():
    t = SequenceTracker()
    t.observe(RGB, 'p', 1)
    t.observe(RGB, 'p', None)
    t.observe(RGB, 'p', SEQUENCE_NUMBER_UNSUPPORTED)
    t.observe(RGB, 'p', 2)
    assert t.received(RGB) == 4 and t.dropped(RGB) == 0
    with pytest.raises(BagError, match='sequence'):
        t.observe(RGB, 'p', -1)


def test_sequence_tracker_topics_are_separate():
    t = SequenceTracker()
    t.observe(RGB, 'p', 1)
    t.observe(RGB, 'p', 3)
    t.observe(NOTE, 'p', 1)
    t.observe(NOTE, 'p', 2)
    assert t.summary() == {NOTE: {'received': 2, 'dropped': 0},
                           RGB: {'received': 2, 'dropped': 1}}
    assert t.received('/unknown') == 0 and t.dropped('/unknown') == 0


def _write_mixed(path: Path, chunks_installed: bool, monkeypatch) -> bytes:
    from stereofas_ros.bag import mcapchunks

    monkeypatch.setattr(mcapchunks, 'install',
                        mcapchunks.install if chunks_installed else (lambda storage: False))
    with BagWriter(path, background=False, flush_interval_s=1e9) as bag:
        bag.add_topic(NOTE, STRING)
        bag.add_topic(RGB, IMAGE)
        bag.write(NOTE, T0, string_cdr('start'))
        for i in range(12):
            bag.write(RGB, T0 + i * 1000, image_cdr(i, 640 if i % 3 else 160, 240))
            if i % 4 == 0:
                bag.write(NOTE, T0 + i * 1000 + 1, string_cdr('n' * i))
        bag.checkpoint()  # a chunk closed by the caller, then more messages
        bag.write(RGB, T0 + 99_000, bytearray(image_cdr(99, 64, 48)))
    return (path / f'{path.name}.mcap').read_bytes()


def _without_crcs(data: bytes) -> tuple[bytes, list[int]]:
    """The file with its chunk and summary CRCs zeroed (as rosbags writes them), and them."""
    from stereofas_ros.bag.mcaprecords import MCAP_MAGIC, OP_CHUNK, split_records

    out = bytearray(data)
    crcs = []
    records, _ = split_records(memoryview(data)[len(MCAP_MAGIC):])
    for op, _, body, _ in records:
        if op == OP_CHUNK:
            at = len(MCAP_MAGIC) + body + 24  # after start, end, uncompressed size
            crcs.append(int.from_bytes(out[at:at + 4], 'little'))
            out[at:at + 4] = bytes(4)
    crcs.append(int.from_bytes(out[-12:-8], 'little'))
    out[-12:-8] = bytes(4)
    return bytes(out), crcs


def test_piece_chunks_write_exactly_the_file_rosbags_writes(tmp_path, monkeypatch):
    """mcapchunks keeps messages by reference instead of copying them five times: the MCAP
    file must not change by a byte but for the CRCs it fills in (the bag folder name is in
    the file: both are 'bag'), and those CRCs are right (the mcap library checks them)."""
    ours = _write_mixed(tmp_path / 'a' / 'bag', True, monkeypatch)
    theirs = _write_mixed(tmp_path / 'b' / 'bag', False, monkeypatch)
    assert len(ours) > 3_000_000
    bare, crcs = _without_crcs(ours)
    assert bare == _without_crcs(theirs)[0]
    assert len(crcs) >= 4 and all(crcs)  # every chunk's and the summary's
    with open(tmp_path / 'a' / 'bag' / 'bag.mcap', 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        assert sum(1 for _ in reader.iter_messages()) == 17


def test_piece_chunks_copy_buffers_the_caller_may_reuse(tmp_path):
    path = tmp_path / 'bag'
    buf = bytearray(image_cdr(1, 64, 48))
    want = bytes(buf)
    with BagWriter(path, background=False) as bag:
        bag.add_topic(RGB, IMAGE)
        bag.write(RGB, T0, buf)
        bag.write(RGB, T0 + 1, memoryview(buf))
        buf[40:] = b'\x00' * (len(buf) - 40)  # the caller reuses its buffer before the close
    with Reader(path) as reader:
        assert [bytes(r) for _, _, r in reader.messages()] == [want, want]


def test_piece_chunks_fall_back_to_the_plain_writer_on_another_rosbags(tmp_path, monkeypatch):
    """mcapchunks patches rosbags 0.11's writer internals: on another version it leaves the
    writer alone and says so once; the bags are rosbags' own and read back the same."""
    from stereofas_ros.bag import mcapchunks

    assert mcapchunks.rosbags_supported(mcapchunks.ROSBAGS_VERSION)  # the pinned one
    assert not mcapchunks.rosbags_supported('0.12.0')
    assert not mcapchunks.rosbags_supported('0.10.9')
    assert not mcapchunks.rosbags_supported('not a version')
    monkeypatch.setattr(mcapchunks, 'ROSBAGS_VERSION', '0.12.0')
    raw = image_cdr(1, 64, 48)
    with pytest.warns(RuntimeWarning, match='rosbags 0.12.0') as caught:
        for name in ('a', 'b'):  # two bags, one warning
            with BagWriter(tmp_path / name, background=False) as bag:
                bag.add_topic(RGB, IMAGE)
                assert not isinstance(bag._writer.storage.chunk.bio, mcapchunks.PieceBuffer)
                bag.write(RGB, T0, raw)
    assert len([w for w in caught if 'mcapchunks' in str(w.message)]) == 1
    for name in ('a', 'b'):
        with Reader(tmp_path / name) as reader:
            assert [bytes(r) for _, _, r in reader.messages()] == [raw]


def test_piece_chunks_fall_back_when_the_writer_internals_changed():
    from types import SimpleNamespace

    from stereofas_ros.bag import mcapchunks

    class Changed(SimpleNamespace):
        def write(self, *args):
            pass

        def close_chunk(self):
            pass

    storage = Changed(chunk=None, chunks=[], bio=None, channel_stats={}, compression='',
                      message_start_time=0, message_end_time=0)
    with pytest.warns(RuntimeWarning, match='pending chunk is not a dataclass'):
        assert mcapchunks.install(storage) is False
    assert storage.chunk is None  # nothing changed
