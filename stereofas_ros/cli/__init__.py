"""``stereofas``: the user CLI for everything that is not a node (offline work, the demo).

Each subcommand is a module of this package with ``add_parser(subparsers)`` that registers
its parser and sets ``func``; modules are found automatically.
"""

from __future__ import annotations

import argparse
import importlib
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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except StereofasError as exc:
        print(f'stereofas {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
