"""Writing files safely: atomic replacement with a ``.bak`` of the previous file, private
folders. Every module that writes a calibration, a session file or a report uses these."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from stereofas_ros.contract import DIR_MODE


def atomic_write_text(path: str | os.PathLike[str], text: str, mode: int = 0o644,
                      backup: bool = True) -> Path:
    """Write ``text`` to ``path`` atomically; keep a previous file as ``path.bak``."""
    return atomic_write_bytes(path, text.encode('utf-8'), mode=mode, backup=backup)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, mode: int = 0o644,
                       backup: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically; keep a previous file as ``path.bak``."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f'.{p.name}.', suffix='.tmp', dir=p.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        if backup and p.exists():
            bak = p.with_name(p.name + '.bak')
            shutil.copy2(p, bak)  # copy, not move: p stays in place until replaced
        os.replace(tmp, p)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return p


def mkdir_private(path: str | os.PathLike[str], exist_ok: bool = False) -> Path:
    """``mkdir`` with mode 0700 whatever the umask; FileExistsError unless ``exist_ok`` (an
    existing folder is then made 0700 too)."""
    p = Path(path)
    try:
        os.mkdir(p, DIR_MODE)
    except FileExistsError:
        if not exist_ok or not p.is_dir():
            raise
    os.chmod(p, DIR_MODE)
    return p


def makedirs_private(path: str | os.PathLike[str]) -> Path:
    """``path`` and its missing parents, each made 0700 (existing ones are left as they
    are)."""
    p = Path(path)
    missing = []
    while not p.is_dir():
        missing.append(p)
        p = p.parent
    for m in reversed(missing):
        mkdir_private(m, exist_ok=True)
    return Path(path)
