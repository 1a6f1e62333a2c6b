"""``stereofas``: the user CLI for everything that is not a node (offline work, the demo).

Each subcommand is a module of this package with ``add_parser(subparsers)`` that registers
its parser and sets ``func``; modules are found automatically. Every failure is one line,
``stereofas <cmd>: error: ...``, and exit code 2 (``STEREOFAS_TRACEBACK=1`` shows the
traceback of an unexpected one).
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from stereofas_ros.errors import StereofasError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='stereofas', description=__doc__.split('\n')[0])
    sub = parser.add_subparsers(dest='command', required=True)
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith('_'):
            continue
        module = importlib.import_module(f'{__name__}.{info.name}')
        if hasattr(module, 'add_parser'):
            module.add_parser(sub)
    return parser


# The exit status of a process that SIGPIPE ended (128 + 13), as for `ls | head`.
EXIT_BROKEN_PIPE = 141


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, so that a closed pipe is seen below and not at exit
        return code
    except BrokenPipeError:
        # `stereofas bag info BAG | head`: the reader is gone. Point stdout at /dev/null so
        # that the interpreter's own flush at exit does not complain again (the Python
        # documentation's recipe, "Note on SIGPIPE").
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE
    except StereofasError as exc:
        print(f'stereofas {args.command}: error: {one_line(str(exc))}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as exc:  # noqa: BLE001 - the one error path: a line, never a traceback
        if os.environ.get('STEREOFAS_TRACEBACK'):
            raise
        print(f'stereofas {args.command}: error: {describe_exception(exc)}', file=sys.stderr)
        return 2


def one_line(text: str) -> str:
    """An error's text on one line (the lines of a multi-line one joined by '; ')."""
    return '; '.join(line.strip() for line in text.splitlines() if line.strip())


def describe_exception(exc: BaseException) -> str:
    """One line for an exception nobody raised on purpose: the file and the system's reason
    for an OSError, 'out of memory' for a MemoryError, else its type and text."""
    if isinstance(exc, MemoryError):
        return f'out of memory ({exc})' if str(exc) else 'out of memory'
    if isinstance(exc, OSError) and exc.strerror:
        where = f'{exc.filename}: ' if exc.filename else ''
        return f'{where}{exc.strerror}'
    text = str(exc).splitlines()[0] if str(exc) else ''
    return f'{type(exc).__name__}: {text}' if text else type(exc).__name__
