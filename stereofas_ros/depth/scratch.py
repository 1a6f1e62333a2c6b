"""Per-thread scratch arrays and cached constant arrays of the matcher.

The matcher's per-frame temporaries come from :func:`thread_scratch` (one :class:`Scratch`
per thread), keyed by name: which names a step may reuse is written beside it (``see ...``
notes in the refinement and the filters). :func:`const_array` and :func:`as_mask` are the
sources and masks of OpenCV's masked copies.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Hashable
from typing import TypeVar

import numpy as np

T = TypeVar('T')


class Scratch:
    """Per-thread scratch arrays, reused from frame to frame.

    A fresh temporary of a megabyte costs its page faults on every frame (the allocator
    hands large blocks back to the system when they are freed): some 3000 per 640x400
    frame, more time than much of the arithmetic. Keyed by (name, shape, dtype); nothing
    handed out here may escape to a caller.
    """

    def __init__(self) -> None:
        self._arrays: dict[tuple[str, tuple[int, ...], str], np.ndarray] = {}
        self._objects: dict[Hashable, object] = {}

    def __call__(self, name: str, shape: tuple[int, ...], dtype: type = np.float32
                 ) -> np.ndarray:
        key = (name, tuple(shape), np.dtype(dtype).str)
        arr = self._arrays.get(key)
        if arr is None:
            if len(self._arrays) > 512:  # many image sizes: start afresh
                self._arrays.clear()
            arr = self._arrays[key] = np.empty(shape, dtype)
        return arr

    def cached(self, key: Hashable, make: Callable[[], T]) -> T:
        """The object made by ``make()`` for ``key``, kept between calls (e.g. a coarse
        StereoBM, which keeps its work buffers)."""
        obj = self._objects.get(key)
        if obj is None:
            if len(self._objects) > 16:
                self._objects.clear()
            obj = self._objects[key] = make()
        return obj  # type: ignore[return-value]


_TLS = threading.local()


def thread_scratch() -> Scratch:
    """The calling thread's :class:`Scratch`."""
    ws = getattr(_TLS, 'scratch', None)
    if ws is None:
        ws = _TLS.scratch = Scratch()
    return ws


_CONSTS: dict[tuple[tuple[int, ...], str, float], np.ndarray] = {}


def const_array(shape: tuple[int, ...], dtype: type, value: float) -> np.ndarray:
    """A cached read-only array filled with ``value`` (a source for masked copies)."""
    key = (tuple(shape), np.dtype(dtype).str, float(value))
    arr = _CONSTS.get(key)
    if arr is None:
        if len(_CONSTS) > 64:
            _CONSTS.clear()
        arr = np.full(shape, value, dtype)
        arr.flags.writeable = False
        _CONSTS[key] = arr
    return arr


def as_mask(b: np.ndarray) -> np.ndarray:
    """A bool array as an OpenCV mask (uint8 0 / 1, no copy)."""
    return b.view(np.uint8)
