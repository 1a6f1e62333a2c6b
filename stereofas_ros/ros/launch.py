"""Start nodes as separate processes (there is no ros2 launch wheel); used by the CLI and tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def param_arg(name: str, value: Any) -> str:
    """One ``-p`` argument; strings are YAML-quoted so '01' stays a string."""
    if isinstance(value, bool):
        text = 'true' if value else 'false'
    elif isinstance(value, (int, float)):
        text = repr(value)
    elif isinstance(value, (list, tuple)):
        text = '[' + ', '.join(_quote(str(v)) for v in value) + ']'
    else:
        text = _quote(str(value))
    return f'{name}:={text}'


def _quote(s: str) -> str:
    return "'" + s.replace("'", "''") + "'"


class NodeProcess:
    """``python -m stereofas_ros.nodes.<name> --ros-args -p ...`` as a child process."""

    def __init__(self, name: str, params: Mapping[str, Any] | None = None, *,
                 namespace: str | None = None, env: Mapping[str, str] | None = None,
                 log: Path | None = None, params_file: Path | None = None) -> None:
        cmd = [sys.executable, '-m', f'stereofas_ros.nodes.{name}', '--ros-args']
        if params_file is not None:
            cmd += ['--params-file', str(params_file)]
        for k, v in (params or {}).items():
            cmd += ['-p', param_arg(k, v)]
        if namespace is not None:
            cmd += ['-r', f'__ns:={namespace}']
        self.name = name
        self.log_path = log
        env = dict(env if env is not None else os.environ)
        if log is None:
            self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.STDOUT)
        else:
            with open(log, 'wb') as out:
                self.proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)

    def running(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT (a clean shutdown: the recorder closes its bag), then SIGKILL if stuck."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
