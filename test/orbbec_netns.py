"""Running test/orbbec_probe.py inside a network namespace with loopback only (``unshare -n``,
as root): the Orbbec SDK is never run outside one in the tests. ``SKIP`` says why not here."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROBE = Path(__file__).with_name('orbbec_probe.py')


def _why_not() -> str:
    if importlib.util.find_spec('pyorbbecsdk') is None:
        return 'the Orbbec SDK (pyorbbecsdk2) is not installed'
    if os.geteuid() != 0 or shutil.which('unshare') is None or shutil.which('ip') is None:
        return 'needs root, unshare and ip for a network namespace'
    try:
        ok = subprocess.run(['unshare', '-n', 'ip', 'link', 'set', 'lo', 'up'],
                            capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        ok = False
    return '' if ok else 'cannot make a network namespace here (unshare -n)'


SKIP = _why_not()


def run_probe(cwd: Path, *args: str, timeout: float = 60.0) -> dict:
    """The probe's JSON; its exit code and output are in the assertion message otherwise."""
    env = {**os.environ, 'PYTHONPATH': os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get('PYTHONPATH')])])}
    cmd = ['unshare', '-n', 'sh', '-c', 'ip link set lo up && exec "$@"', 'sh',
           sys.executable, str(PROBE), *args]
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)
    lines = [x for x in proc.stdout.splitlines() if x.startswith('PROBE ')]
    assert proc.returncode == 0 and lines, (
        f'probe exit {proc.returncode}\nstdout:\n{proc.stdout[-3000:]}\n'
        f'stderr:\n{proc.stderr[-3000:]}')
    out = json.loads(lines[-1][len('PROBE '):])
    out['stdout'], out['stderr'] = proc.stdout, proc.stderr
    return out
