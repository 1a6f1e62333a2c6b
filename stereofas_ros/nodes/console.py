"""console: the operator's web page for a recording campaign (live views, session form,
protocol, start / stop, status, today's sessions).

Serves http://127.0.0.1:8080 by default; bound to another address it requires a random
token in the URL (printed). With no recorder in the graph it starts the acquisition node on
the synthetic camera as a child process (stopped with the console); otherwise it attaches to
the running graph. ``stereofas console`` is the same program.
"""

from __future__ import annotations

import argparse
import sys

from stereofas_ros.errors import StereofasError
from stereofas_ros.ros.console_main import add_arguments, run


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv[1:])
    ros_args = argv[argv.index('--ros-args') + 1:] if '--ros-args' in argv else []
    own = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    p = argparse.ArgumentParser(prog='console', description=__doc__.split('\n\n')[0])
    add_arguments(p)
    args = p.parse_args(own)
    try:
        return run(args, ros_args)
    except StereofasError as exc:
        print(f'console: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0


if __name__ == '__main__':
    raise SystemExit(main())
