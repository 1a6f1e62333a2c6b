"""Numpy arrays handed between two processes through shared memory: one writer and one reader
per buffer, the buffer an anonymous memory file (``memfd``) whose descriptor is passed over a
Unix socket (no name in /dev/shm to leak, nothing for a resource tracker to clean up: the
memory goes when both sides have closed it).

The writer packs arrays into its buffer (growing it, a new memory file, when they do not fit)
and sends their layout (:data:`Layout`: name, offset, shape, dtype) in a message; the reader
maps the buffer once per memory file and reads the arrays as views. Why by hand: Python's
``multiprocessing.shared_memory`` names its blocks in /dev/shm and, before Python 3.13,
registers the reader's attachment with a resource tracker that unlinks the block when the
reader exits; a memory file passed by descriptor has neither problem.
"""

from __future__ import annotations

import mmap
import os
from collections.abc import Mapping

import numpy as np

ALIGN = 64  # bytes: each array starts on a cache line
Layout = list[tuple[str, int, tuple[int, ...], str]]  # (name, offset, shape, dtype)


def _aligned(n: int) -> int:
    return (n + ALIGN - 1) // ALIGN * ALIGN


class WriteBuffer:
    """The writing side: :meth:`pack` copies arrays in and returns their layout and, when the
    buffer had to grow, the new memory file's descriptor to send (None otherwise; the writer
    keeps its own descriptor open until the next growth or :meth:`close`)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.fd = -1
        self.size = 0
        self._map: mmap.mmap | None = None

    def _grow(self, size: int) -> int:
        self.close()
        size = max(size, 1 << 20) * 3 // 2  # room for a slightly larger frame
        self.fd = os.memfd_create(self.name, os.MFD_CLOEXEC)
        os.ftruncate(self.fd, size)
        self._map = mmap.mmap(self.fd, size)
        self.size = size
        return self.fd

    def pack(self, arrays: Mapping[str, np.ndarray]) -> tuple[Layout, int | None]:
        layout: Layout = []
        end = 0
        for name, a in arrays.items():
            layout.append((name, end, tuple(a.shape), a.dtype.str))
            end = _aligned(end + a.nbytes)
        new_fd = self._grow(end) if end > self.size else None
        assert self._map is not None or not layout
        for (_, off, shape, dtype), a in zip(layout, arrays.values(), strict=True):
            view = np.ndarray(shape, np.dtype(dtype), buffer=self._map, offset=off)
            np.copyto(view, a)
        return layout, new_fd

    def close(self) -> None:
        if self._map is not None:
            self._map.close()
            self._map = None
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1
        self.size = 0


class ReadBuffer:
    """The reading side: :meth:`attach` a memory file received from the writer (the last one
    replaces the previous), :meth:`unpack` a layout into views of it (valid until the writer
    packs again: copy what must outlive that)."""

    def __init__(self) -> None:
        self._map: mmap.mmap | None = None

    def attach(self, fd: int) -> None:
        self.close()
        try:
            self._map = mmap.mmap(fd, os.fstat(fd).st_size, prot=mmap.PROT_READ)
        finally:
            os.close(fd)

    def unpack(self, layout: Layout) -> dict[str, np.ndarray]:
        if layout and self._map is None:
            raise ValueError('expected a shared buffer attached before arrays, got none')
        return {name: np.ndarray(shape, np.dtype(dtype), buffer=self._map, offset=off)
                for name, off, shape, dtype in layout}

    def close(self) -> None:
        if self._map is not None:
            try:
                self._map.close()
            except BufferError:  # views still alive: the mapping goes with the last of them
                pass
            self._map = None
