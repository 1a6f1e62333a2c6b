"""A stage in a child process (pipeline.StageProcess) and the shared-memory arrays it hands
over: the same outputs as the stage run here, errors raised here with their message, a child
that died started again, larger frames after smaller ones, no ROS in the child, the child
gone with close()."""

from __future__ import annotations

import os
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from stereofas_ros.camera import default_rig_dir, load_rig
from stereofas_ros.depth import MatcherConfig
from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline import (
    AlignParams,
    AlignStage,
    DepthStage,
    RemoteAlignStage,
    RemoteDepthStage,
    StageProcess,
    load_depth_calibration,
)
from stereofas_ros.pipeline.shared_arrays import ReadBuffer, WriteBuffer
from stereofas_ros.sources.materials import Material
from stereofas_ros.sources.synthetic import SyntheticSource
from stereofas_ros.sources.synthetic_config import SyntheticConfig


@pytest.fixture(scope='module')
def frames():
    rig = load_rig(str(default_rig_dir())).at_resolution((640, 400), (640, 480))
    source = SyntheticSource(rig, SyntheticConfig(material=Material('live')))
    projector, reference = load_depth_calibration()
    return rig, projector, reference, [source.grab(i) for i in range(3)]


def test_shared_arrays_round_trip_and_grow():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    writer, reader = WriteBuffer('t'), ReadBuffer()
    try:
        small = {'u8': np.arange(12, dtype=np.uint8).reshape(3, 4),
                 'f32': np.linspace(0, 1, 7, dtype=np.float32)}
        layout, fd = writer.pack(small)
        assert fd is not None  # the first pack makes the memory file
        socket.send_fds(a, [b'x'], [fd])
        _, fds, _, _ = socket.recv_fds(b, 10, 1)
        reader.attach(fds[0])
        got = reader.unpack(layout)
        for k, v in small.items():
            np.testing.assert_array_equal(got[k], v)
            assert got[k].dtype == v.dtype and not got[k].flags.writeable
            assert got[k].ctypes.data % 64 == 0
        del got
        layout, fd = writer.pack({'u8': small['u8'] + 1})
        assert fd is None  # it fits: the same memory file
        np.testing.assert_array_equal(reader.unpack(layout)['u8'], small['u8'] + 1)
        big = {'u16': np.arange(800 * 1280, dtype=np.uint16).reshape(800, 1280),
               'rgb': np.full((960, 1280, 3), 7, np.uint8)}
        layout, fd = writer.pack(big)
        assert fd is not None  # grown: a new memory file to send
        socket.send_fds(a, [b'x'], [fd])
        _, fds, _, _ = socket.recv_fds(b, 10, 1)
        reader.attach(fds[0])
        got = reader.unpack(layout)
        np.testing.assert_array_equal(got['u16'], big['u16'])
        np.testing.assert_array_equal(got['rgb'], big['rgb'])
    finally:
        writer.close()
        reader.close()
        a.close()
        b.close()


def test_depth_and_align_in_a_child_equal_the_stages_here(frames):
    rig, projector, reference, caps = frames
    depth_here, align_here = DepthStage(projector, reference, MatcherConfig()), AlignStage()
    procs = StageProcess('depth'), StageProcess('align')
    try:
        depth = RemoteDepthStage(procs[0], projector, reference, MatcherConfig(), 1)
        align = RemoteAlignStage(procs[1], AlignParams(), 1)
        for i, cap in enumerate(caps):
            d = depth.depth_mm(rig.ir, cap.speckle)
            np.testing.assert_array_equal(d, depth_here.depth_mm(rig.ir, cap.speckle))
            assert np.count_nonzero(d) > 0.3 * d.size
            out = align.run(d, cap.ir, cap.rgb, rig.ir, rig.rgb, rig.T_rgb_from_ir)
            ref = align_here.run(d, cap.ir, cap.rgb, rig.ir, rig.rgb, rig.T_rgb_from_ir)
            assert align.rebuilt == (i == 0) == align_here.rebuilt
            for name in ('depth_mm', 'ir', 'rgbi'):
                np.testing.assert_array_equal(getattr(out, name), getattr(ref, name))
            np.testing.assert_array_equal(out.alignment.source_index,
                                          ref.alignment.source_index)
            assert out.depth_mm.flags.writeable  # copies: they outlive the next call
        # a child process each, without ROS
        for proc in procs:
            maps = Path(f'/proc/{proc.pid}/maps').read_text()
            assert 'cv2' in maps and '_rclpy' not in maps
    finally:
        for proc in procs:
            proc.close()


def test_results_as_views_hold_until_the_next_call(frames):
    """copy_results=False (the acquisition's align process): read-only views of the shared
    buffer, equal to the stage's outputs here, which the next frame's results overwrite."""
    rig, projector, reference, caps = frames
    here = AlignStage()
    depth_here = DepthStage(projector, reference, MatcherConfig())
    depth = [depth_here.depth_mm(rig.ir, c.speckle) for c in caps[:2]]
    proc = StageProcess('align', copy_results=False)
    try:
        align = RemoteAlignStage(proc, AlignParams(), 1)
        args = (rig.ir, rig.rgb, rig.T_rgb_from_ir)
        first = align.run(depth[0], caps[0].ir, caps[0].rgb, *args)
        expected = here.run(depth[0], caps[0].ir, caps[0].rgb, *args)
        for name in ('depth_mm', 'ir', 'rgbi'):
            np.testing.assert_array_equal(getattr(first, name), getattr(expected, name))
            assert not getattr(first, name).flags.writeable
        kept = first.depth_mm.copy()
        second = align.run(depth[1], caps[1].ir, caps[1].rgb, *args)
        np.testing.assert_array_equal(
            second.depth_mm, here.run(depth[1], caps[1].ir, caps[1].rgb, *args).depth_mm)
        assert not np.array_equal(kept, second.depth_mm)  # another frame, another depth
        np.testing.assert_array_equal(first.depth_mm, second.depth_mm)  # the buffer reused
    finally:
        proc.close()


@pytest.fixture
def remote_depth(frames):
    """A depth process, initialised with the paper rig's reference, and its stage."""
    _, projector, reference, _ = frames
    proc = StageProcess('depth')
    try:
        yield proc, RemoteDepthStage(proc, projector, reference, MatcherConfig())
    finally:
        proc.close()


def test_an_error_in_the_child_is_raised_here_and_the_child_goes_on(frames, remote_depth):
    rig, caps = frames[0], frames[3]
    proc, depth = remote_depth
    with pytest.raises(StereofasError, match='reference size 640x400, got 640x100'):
        depth.depth_mm(rig.ir, caps[0].speckle[:100])
    assert depth.depth_mm(rig.ir, caps[0].speckle).shape == (400, 640)
    with pytest.raises(StereofasError, match="server factory 'module:function'"):
        proc.init('stereofas_ros.pipeline.stages:no_such_server')


def test_a_child_that_died_is_started_again_as_it_was_initialised(frames, remote_depth):
    rig, caps = frames[0], frames[3]
    proc, depth = remote_depth
    first = depth.depth_mm(rig.ir, caps[0].speckle)
    pid = proc.pid
    assert pid is not None
    os.kill(pid, signal.SIGKILL)
    with pytest.raises(StereofasError, match=r'exit code -9\); it starts again'):
        depth.depth_mm(rig.ir, caps[0].speckle)
    again = depth.depth_mm(rig.ir, caps[0].speckle)  # a new child, the same reference
    assert proc.pid not in (None, pid)
    np.testing.assert_array_equal(again, first)


def test_a_child_that_hangs_is_killed_and_started_again(frames, monkeypatch):
    rig, projector, reference, caps = frames
    from stereofas_ros.pipeline import stage_process

    monkeypatch.setattr(stage_process, 'ANSWER_TIMEOUT_S', 1.0)
    proc = StageProcess('depth')
    try:
        depth = RemoteDepthStage(proc, projector, reference, MatcherConfig())
        pid = proc.pid
        assert pid is not None
        os.kill(pid, signal.SIGSTOP)  # a child that never answers
        with pytest.raises(StereofasError, match=r'no answer within 1 s \(killed\)'):
            depth.depth_mm(rig.ir, caps[0].speckle)
        assert not Path(f'/proc/{pid}').exists()  # killed and reaped
        monkeypatch.setattr(stage_process, 'ANSWER_TIMEOUT_S', 30.0)  # a loaded machine
        assert depth.depth_mm(rig.ir, caps[0].speckle).shape == (400, 640)
        assert proc.pid not in (None, pid)
    finally:
        proc.close()


def test_a_larger_stream_after_a_smaller_one(frames):
    """Re-initialised for the sensor's 1280x800 (the buffers grow) after 640x400."""
    rig, projector, reference, caps = frames
    big_rig = load_rig(str(default_rig_dir())).at_resolution((1280, 800), (1280, 960))
    big = SyntheticSource(big_rig, SyntheticConfig(material=Material('live'))).grab(0)
    big_ref = np.asarray(SyntheticSource(big_rig, SyntheticConfig()).reference_image())
    proc = StageProcess('depth')
    try:
        RemoteDepthStage(proc, projector, reference, MatcherConfig())
        depth = RemoteDepthStage(proc, projector, big_ref, MatcherConfig())
        d = depth.depth_mm(big_rig.ir, big.speckle)
        here = DepthStage(projector, big_ref, MatcherConfig()).depth_mm(big_rig.ir, big.speckle)
        np.testing.assert_array_equal(d, here)
    finally:
        proc.close()


def test_close_ends_the_child():
    proc = StageProcess('depth')
    pid = proc.pid
    assert pid is not None and Path(f'/proc/{pid}').exists()
    proc.close()
    deadline = time.monotonic() + 5.0
    while Path(f'/proc/{pid}').exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not Path(f'/proc/{pid}').exists()
    with pytest.raises(StereofasError, match='initialised'):
        proc.call({})
