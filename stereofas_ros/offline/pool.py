"""FramePool: frames to worker processes and results back in order, through shared
memory."""

from __future__ import annotations

import multiprocessing
from collections import deque
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import cv2

from stereofas_ros.errors import StereofasError
from stereofas_ros.offline.calibration import OfflineCalibration
from stereofas_ros.offline.frame_processor import FrameProcessor, FrameResult
from stereofas_ros.offline.frames import Frame
from stereofas_ros.pipeline import PipelineParams

SLOT_BYTES = 32 << 20  # a frame's messages and results, to and from a worker (see _Slots)


_WORKER: FrameProcessor | None = None


_WORKER_SLOTS: list[SharedMemory] = []


def _init_worker(calibration: OfflineCalibration, params: PipelineParams, recompute: bool,
                 raw_exports: bool,
                 slot_names: Sequence[str] = ()) -> None:
    global _WORKER, _WORKER_SLOTS
    cv2.setNumThreads(1)  # one process per core already
    _WORKER = FrameProcessor(calibration, params, recompute, raw_exports)
    _WORKER_SLOTS = [SharedMemory(name=n) for n in slot_names]


def _work(frame: Frame, mode: str) -> FrameResult:
    assert _WORKER is not None
    return _WORKER.run(frame, mode)


_SlotIndex = list[tuple[str, int, int]]


def _pack(buf: memoryview, start: int, items: Mapping[str, bytes]
          ) -> tuple[_SlotIndex, int] | None:
    """Copy ``items`` into ``buf`` from ``start``: (key, offset, length) per item and the end,
    or None if they do not fit."""
    index, pos = [], start
    for key, data in items.items():
        n = len(data)
        if pos + n > len(buf):
            return None
        buf[pos:pos + n] = data
        index.append((key, pos, n))
        pos += n
    return index, pos


def _slot_buffer(shm: SharedMemory) -> memoryview:
    """The memory of an open slot (``SharedMemory.buf`` is None once closed)."""
    buf = shm.buf
    if buf is None:
        raise StereofasError(f'expected an open shared-memory slot, got {shm.name} closed')
    return buf


def _unpack(buf: memoryview, index: _SlotIndex) -> dict[str, bytes]:
    return {key: bytes(buf[pos:pos + n]) for key, pos, n in index}


_OUT_FIELD = {'bag': 'messages', 'export': 'png'}  # the bulky part of a result, per mode


def _work_in_slot(slot: int, index: _SlotIndex, meta: tuple[int, int, int], mode: str
                  ) -> tuple[FrameResult, _SlotIndex | None]:
    """:func:`_work` on a frame whose messages are in shared-memory slot ``slot``; the
    result's messages (or PNGs) go back through the same slot when they fit after the
    input, else through the pipe with the rest of the result."""
    buf = _slot_buffer(_WORKER_SLOTS[slot])
    res = _work(Frame(*meta, messages=_unpack(buf, index)), mode)
    name = _OUT_FIELD.get(mode)
    if name is None:
        return res, None
    start = max((pos + n for _, pos, n in index), default=0)
    packed = _pack(buf, start, getattr(res, name))
    if packed is None:
        return res, None
    setattr(res, name, {})
    return res, packed[0]


class _Slots:
    """Shared-memory buffers that carry a frame's messages to a worker and its results back:
    through the pool's pipes, megabytes cost milliseconds of CPU on both sides."""

    def __init__(self, count: int, size: int | None = None) -> None:
        self.blocks: list[SharedMemory] = []
        try:
            for _ in range(count):
                self.blocks.append(SharedMemory(create=True, size=size or SLOT_BYTES))
        except BaseException:
            self.close()
            raise
        self.free = list(range(count))

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.blocks]

    def put(self, frame: Frame) -> tuple[int, _SlotIndex] | None:
        """A free slot holding the frame's messages, or None (no slot free, too large)."""
        if not self.free:
            return None
        slot = self.free[-1]
        packed = _pack(_slot_buffer(self.blocks[slot]), 0, frame.messages)
        if packed is None:
            return None
        self.free.pop()
        return slot, packed[0]

    def take(self, slot: int, res: FrameResult, index: _SlotIndex | None, mode: str
             ) -> FrameResult:
        """The full result of a frame sent in ``slot``; the slot is free again."""
        if index is not None:
            setattr(res, _OUT_FIELD[mode], _unpack(_slot_buffer(self.blocks[slot]), index))
        self.release(slot)
        return res

    def release(self, slot: int) -> None:
        self.free.append(slot)

    def close(self) -> None:
        for b in self.blocks:
            b.close()
            b.unlink()
        self.blocks = []


def mp_context() -> Any:
    """forkserver (else spawn): never a plain fork, which copies OpenCV's worker-thread pool
    of a parent that already ran OpenCV code in a state that deadlocks the child. The fork
    server imports this module once; workers fork from it quickly."""
    if 'forkserver' in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context('forkserver')
        ctx.set_forkserver_preload([__name__])
        return ctx
    return multiprocessing.get_context('spawn')


def warm_up_workers(jobs: int) -> None:
    """Start the fork server now (it imports this module in the background) so that the
    workers of a :class:`FramePool` created a little later start at once."""
    if jobs > 1 and 'forkserver' in multiprocessing.get_all_start_methods():
        from multiprocessing import forkserver

        mp_context()
        forkserver.ensure_running()


class FramePool:
    """Runs :meth:`FrameProcessor.run` on ``jobs`` worker processes (1: in this process),
    results in submission order, at most ``in_flight`` frames outstanding. Frames and results
    travel through shared memory (:class:`_Slots`) where they fit."""

    def __init__(self, calibration: OfflineCalibration, mode: str, jobs: int = 2,
                 recompute: bool = True, raw_exports: bool = False,
                 in_flight: int | None = None, params: PipelineParams | None = None) -> None:
        params = params or PipelineParams()
        if not isinstance(jobs, int) or jobs < 1:
            raise StereofasError(f'expected --jobs >= 1, got {jobs!r}')
        self.mode = mode
        self.jobs = jobs
        self.in_flight = in_flight or 2 * jobs + 1
        self._queue: deque[tuple[Future[Any] | FrameResult, int | None]] = deque()
        self._frames: deque[Frame] = deque()
        self._local: FrameProcessor | None = None
        self._pool: ProcessPoolExecutor | None = None
        self._slots: _Slots | None = None
        if jobs == 1:
            self._local = FrameProcessor(calibration, params, recompute, raw_exports)
        else:
            self._slots = _Slots(self.in_flight)
            try:
                self._pool = ProcessPoolExecutor(
                    jobs, mp_context=mp_context(), initializer=_init_worker,
                    initargs=(calibration, params, recompute, raw_exports,
                              self._slots.names))
            except BaseException:
                self._slots.close()
                raise

    @property
    def pending(self) -> list[Frame]:
        """Frames submitted whose results were not taken yet."""
        return list(self._frames)

    def submit(self, frame: Frame) -> list[FrameResult]:
        """Queue a frame; returns the results that are ready (in order), waiting for the
        oldest while ``in_flight`` frames are outstanding."""
        self._frames.append(frame)
        if self._local is not None:
            self._queue.append((self._local.run(frame, self.mode), None))
        else:
            assert self._pool is not None and self._slots is not None
            put = self._slots.put(frame)
            if put is None:  # through the pipe
                self._queue.append((self._pool.submit(_work, frame, self.mode), None))
            else:
                slot, index = put
                meta = (frame.index, frame.stamp_ns, frame.log_ns)
                try:
                    fut = self._pool.submit(_work_in_slot, slot, index, meta, self.mode)
                except BaseException:
                    self._slots.release(slot)
                    raise
                self._queue.append((fut, slot))
        return self._take(block_while_full=True)

    def _take(self, block_while_full: bool = False, all_: bool = False) -> list[FrameResult]:
        out = []
        while self._queue:
            head, slot = self._queue[0]
            full = block_while_full and len(self._queue) >= self.in_flight
            if isinstance(head, Future) and not (head.done() or full or all_):
                break
            self._queue.popleft()
            self._frames.popleft()
            if not isinstance(head, Future):
                out.append(head)
            elif slot is None:
                out.append(head.result())
            else:
                assert self._slots is not None
                try:
                    res, index = head.result()
                except BaseException:
                    self._slots.release(slot)
                    raise
                out.append(self._slots.take(slot, res, index, self.mode))
        return out

    def drain(self) -> list[FrameResult]:
        """Every outstanding result, in order."""
        return self._take(all_=True)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        if self._slots is not None:
            self._slots.close()
            self._slots = None

    def __enter__(self) -> FramePool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
