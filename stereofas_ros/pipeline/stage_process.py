"""A stage in a child process of its own: out of the calling process's GIL, with its frames
in shared memory (:mod:`.shared_arrays`).

In one Python process the stages' threads share one interpreter lock: between two OpenCV or
numpy calls a stage waits for it while another stage, the publisher or the bag writer holds
it. A :class:`StageProcess` runs one stage function in a child interpreter instead; the
calling stage thread sends the frame's arrays through shared memory and waits (without the
lock) for the result's arrays. The child is a Python running :func:`main` (it imports numpy,
OpenCV and the pure packages, never ROS), linked to its parent by a Unix socket: it exits
when the parent closes it or dies.

The function is made in the child by a *server factory*, named ``'module:function'`` and
called with the arrays and keyword arguments of :meth:`StageProcess.init` (e.g. the
reference image and the matcher's configuration); each :meth:`StageProcess.call` then calls
what it returned with the frame's arrays (read-only views of the shared buffer, valid during
the call) and keyword arguments, and gets back a dict whose arrays come through shared memory
and whose other values are pickled. The arrays are copies, so that they outlive the next call;
with ``copy_results=False`` they are read-only views of the shared buffer, valid until the
next call (for a caller done with them by then). An exception in the child is raised in the
parent (its message kept); a child that died, or did not answer within ``ANSWER_TIMEOUT_S``
(killed), is started again, and initialised as before, at the next call.
"""

from __future__ import annotations

import importlib
import pickle
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline.shared_arrays import Layout, ReadBuffer, WriteBuffer

MAX_MESSAGE = 1 << 20  # bytes of one pickled message (layouts, models, small values)
ANSWER_TIMEOUT_S = 30.0  # a child that does not answer a request within this is killed
CHILD = ('import sys; from stereofas_ros.pipeline.stage_process import main;'
         ' sys.exit(main(sys.argv[1:]))')
Server = Callable[..., Mapping[str, Any]]


def _send(sock: socket.socket, message: Any, fd: int | None) -> None:
    socket.send_fds(sock, [pickle.dumps(message)], [] if fd is None else [fd])


def _receive(sock: socket.socket, buffer: ReadBuffer) -> Any:
    """The next message (None: the other side closed), attaching a memory file sent with
    it."""
    data, fds, _, _ = socket.recv_fds(sock, MAX_MESSAGE, 1)
    for fd in fds:
        buffer.attach(fd)
    return pickle.loads(data) if data else None


def _split(result: Mapping[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    arrays = {k: v for k, v in result.items() if isinstance(v, np.ndarray)}
    return arrays, {k: v for k, v in result.items() if k not in arrays}


class StageProcess:
    """One stage function in a child process; see the module docstring. Thread-safe (calls
    are serialised); ``name`` names it in messages; ``copy_results``: see the module
    docstring."""

    def __init__(self, name: str, copy_results: bool = True) -> None:
        self.name = name
        self.copy_results = copy_results
        self._lock = threading.Lock()
        self._init: tuple[str, dict[str, np.ndarray], dict[str, Any]] | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._sock: socket.socket | None = None
        self._to_child = WriteBuffer(f'{name}-in')
        self._from_child = ReadBuffer()
        self._start()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def _start(self) -> None:
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self._proc = subprocess.Popen([sys.executable, '-c', CHILD, str(child.fileno())],
                                          pass_fds=[child.fileno()], stdin=subprocess.DEVNULL)
        finally:
            child.close()
        parent.settimeout(ANSWER_TIMEOUT_S)
        self._sock = parent
        self._to_child.close()  # a new child: every buffer is sent again
        self._from_child.close()

    def _stop(self) -> int | None:
        """End the child; its exit code (None: there was none)."""
        code = None
        if self._sock is not None:
            self._sock.close()  # the child sees the end of the stream and exits
            self._sock = None
        if self._proc is not None:
            try:
                code = self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                code = self._proc.wait()
            self._proc = None
        return code

    def _request(self, kind: str, what: str, arrays: Mapping[str, np.ndarray],
                 kwargs: Mapping[str, Any]) -> dict[str, Any]:
        assert self._sock is not None
        layout, fd = self._to_child.pack(arrays)
        hung = False
        try:
            _send(self._sock, (kind, what, layout, dict(kwargs)), fd)
            reply = _receive(self._sock, self._from_child)
        except TimeoutError:
            reply, hung = None, True
            assert self._proc is not None
            self._proc.kill()
        except OSError:
            reply = None
        if reply is None:
            code = self._stop()
            got = (f'no answer within {ANSWER_TIMEOUT_S:g} s (killed)' if hung
                   else f'its end (exit code {code})')
            raise StereofasError(f'expected the {self.name} process to answer, got {got};'
                                 ' it starts again at the next frame')
        status, payload = reply
        if status == 'error':
            raise payload
        out_layout, values = payload
        out: dict[str, Any] = self._from_child.unpack(out_layout)
        if self.copy_results:
            out = {k: v.copy() for k, v in out.items()}
        out.update(values)
        return out

    def init(self, factory: str, arrays: Mapping[str, np.ndarray] | None = None,
             **kwargs: Any) -> None:
        """Make the stage function in the child: ``factory`` ('module:function') called with
        ``arrays`` and ``kwargs``; its exception is raised here."""
        with self._lock:
            self._init = (factory, dict(arrays or {}), kwargs)
            if self._sock is None:
                self._start()
            self._request('init', factory, self._init[1], kwargs)

    def call(self, arrays: Mapping[str, np.ndarray], **kwargs: Any) -> dict[str, Any]:
        """The stage function on one frame (see the module docstring)."""
        with self._lock:
            if self._init is None:
                raise StereofasError(f'expected the {self.name} process initialised, got'
                                     ' a call first')
            if self._sock is None:  # it died: a new one, as it was initialised
                self._start()
                factory, init_arrays, init_kwargs = self._init
                self._request('init', factory, init_arrays, init_kwargs)
            return self._request('call', '', arrays, kwargs)

    def close(self) -> None:
        with self._lock:
            self._stop()
            self._to_child.close()
            self._from_child.close()


# -- the child --------------------------------------------------------------------------------


def _factory(path: str) -> Callable[..., Server]:
    module, _, name = path.partition(':')
    fn = getattr(importlib.import_module(module), name, None)
    if not callable(fn):
        raise StereofasError(f"expected a server factory 'module:function', got {path!r}")
    return fn


def serve(sock: socket.socket) -> None:
    """The child's loop: one request, one reply, until the parent closes the socket."""
    received, reply_buffer = ReadBuffer(), WriteBuffer('stage-out')
    server: Server | None = None
    while True:
        request = _receive(sock, received)
        if request is None:
            return
        kind, what, layout, kwargs = request
        fd = None
        try:
            arrays = received.unpack(layout)
            if kind == 'init':  # its arrays are kept: copies (the buffer is reused)
                server = _factory(what)(**{k: v.copy() for k, v in arrays.items()}, **kwargs)
                result: Mapping[str, Any] = {}
            elif server is None:
                raise StereofasError('expected an init before a call, got a call')
            else:
                result = server(**arrays, **kwargs)
            out, values = _split(result)
            out_layout: Layout
            out_layout, fd = reply_buffer.pack(out)
            reply: tuple[str, Any] = ('ok', (out_layout, values))
        except Exception as exc:  # noqa: BLE001 - raised in the parent, the child goes on
            try:
                pickle.dumps(exc)
                reply = ('error', exc)
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                reply = ('error', StereofasError(f'{type(exc).__name__}: {exc}'))
        _send(sock, reply, fd)


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent ends it (Ctrl-C reaches both)
    with socket.socket(fileno=int(argv[0])) as sock:
        serve(sock)
    return 0
