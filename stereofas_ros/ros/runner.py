"""The few lines every node's ``main`` shares: DDS profile, init, spin, clean shutdown.

A node that cannot start (a bad parameter value at start-up, a file it cannot use: a
:class:`~stereofas_ros.errors.StereofasError` raised while it is built) is one FATAL log line
and exit code 2, never a traceback. A running node survives an unexpected exception out of any
callback (:func:`spin_once_guarded`): one ERROR line with the cause, counted on the node
(``callback_errors``) and in its /diagnostics (status ``<node>: errors``)."""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any

from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.dds import apply_default_dds_profile
from stereofas_ros.ros.params import Param

SIGNAL_POLL_S = 0.1  # longest wait before a SIGINT / SIGTERM is seen
EXIT_CANNOT_START = 2  # the node could not be built (see the log line)


def usage(name: str, summary: str, specs: Sequence[Param]) -> str:
    lines = [f'usage: {name} [--ros-args -p NAME:=VALUE ...]', '', summary, '', 'parameters:']
    for p in specs:
        extra = ' (read-only)' if p.read_only else ''
        if p.range is not None:
            extra += f' [{p.range[0]}, {p.range[1]}]'
        if p.choices:
            extra += f' {{{", ".join(p.choices)}}}'
        lines.append(f'  {p.name} = {p.default!r}{extra}\n      {p.description}')
    return '\n'.join(lines)


def describe(exc: BaseException) -> str:
    """One line of an exception: its type and its first line of text."""
    text = str(exc).splitlines()[0] if str(exc) else ''
    return f'{type(exc).__name__}: {text}' if text else type(exc).__name__


def spin_once_guarded(executor: Any, node: Any, timeout_sec: float = SIGNAL_POLL_S) -> bool:
    """``executor.spin_once`` that turns an unexpected exception out of a callback into one
    logged line and a count (the node goes on with the next callback). True if it caught one.
    Shutdown and Ctrl-C pass through."""
    from rclpy.executors import ExternalShutdownException

    try:
        executor.spin_once(timeout_sec=timeout_sec)
    except (KeyboardInterrupt, ExternalShutdownException):
        raise
    except Exception as exc:  # noqa: BLE001 - the one error path of a running node
        if not executor.context.ok():
            return False  # the context went down under a callback: shutting down
        text = describe(exc)
        node.callback_errors = getattr(node, 'callback_errors', 0) + 1
        diag = getattr(node, 'diag', None)
        if diag is not None:
            diag.count_error(text)
        node.get_logger().error(f'callback failed (the node goes on): {text}')
        return True
    return False


def run_node(factory: Callable[[], object], name: str, summary: str, specs: Sequence[Param],
             args: list[str] | None = None) -> int:
    """Run one node until Ctrl-C or shutdown; ``--help`` prints its parameters. Returns 0, or
    EXIT_CANNOT_START when ``factory`` raised a StereofasError (logged as one FATAL line)."""
    argv = list(sys.argv if args is None else args)
    own = argv[1:argv.index('--ros-args')] if '--ros-args' in argv else argv[1:]
    if '-h' in own or '--help' in own:
        print(usage(name, summary, specs))
        return 0
    apply_default_dds_profile()
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import (
        ExternalShutdownException,
        MultiThreadedExecutor,
        SingleThreadedExecutor,
    )
    from rclpy.signals import SignalHandlerOptions

    # rclpy's own handlers shut the context down from outside the callback that is running
    # (measured: a SIGTERM cut a running callback short, see test_runner.py), which can be in
    # the middle of a bag write. Ours only note the request; the loop below sees it between
    # callbacks (it waits at most SIGNAL_POLL_S, since a Python handler runs only when the
    # main thread is back in Python). A second signal interrupts at once, for a node stuck in
    # its shutdown.
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    requested: list[int] = []
    old_handlers = {}

    def on_signal(signum: int, _frame: object) -> None:
        if requested:
            raise KeyboardInterrupt
        requested.append(signum)

    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, on_signal)
        try:
            node = factory()
        except (StereofasError, ParameterException) as exc:
            rclpy.logging.get_logger(name).fatal(f'cannot start: {exc}')
            return EXIT_CANNOT_START
        # Nodes whose services wait for other callbacks say so with ``multithreaded``.
        executor = (MultiThreadedExecutor(num_threads=4) if getattr(node, 'multithreaded', False)
                    else SingleThreadedExecutor())
        executor.add_node(node)  # type: ignore[arg-type]
        while not requested and executor.context.ok():
            spin_once_guarded(executor, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            if node is not None:
                close = getattr(node, 'close', None)
                if close is not None:
                    close()
                node.destroy_node()  # type: ignore[attr-defined]
            if rclpy.ok():
                rclpy.shutdown()
        finally:
            for sig, handler in old_handlers.items():
                signal.signal(sig, handler)
    return 0
