"""The calibration in use, copied into the session (``calibration/``, 0700, files 0600)."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from stereofas_ros.contract import CALIBRATION_DIR, DIR_MODE, FILE_MODE
from stereofas_ros.errors import SessionError
from stereofas_ros.files import atomic_write_bytes, mkdir_private


def copy_calibration(files: Iterable[str | os.PathLike[str]],
                     dest_dir: str | os.PathLike[str]) -> list[Path]:
    """Copy calibration files into ``dest_dir/calibration/`` (folder 0700, files 0600).

    Missing files (and folders) are skipped; the returned list holds only the copies made, in
    the order given. Two sources with the same name are kept apart as ``name_2.ext`` ...
    A file that exists but cannot be read raises :class:`SessionError`.
    """
    dest = Path(dest_dir) / CALIBRATION_DIR
    try:
        if not dest.is_dir():
            mkdir_private(dest)
        else:
            os.chmod(dest, DIR_MODE)
    except FileExistsError:
        raise SessionError(f'expected {dest} to be a folder, got a file') from None
    except OSError as exc:
        raise SessionError(f'expected to create {dest}, got: {exc}') from None
    copied: list[Path] = []
    used: set[str] = set()
    for f in files:
        src = Path(f)
        if not src.is_file():
            continue
        try:
            data = src.read_bytes()
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise SessionError(f'expected a readable calibration file {src}, got: {exc}') \
                from None
        name = src.name
        i = 1
        while name in used:
            i += 1
            name = f'{src.stem}_{i}{src.suffix}'
        used.add(name)
        target = dest / name
        atomic_write_bytes(target, data, mode=FILE_MODE, backup=False)
        try:  # keep the calibration's time stamps
            st = src.stat()
            os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
        except OSError:
            pass
        copied.append(target)
    return copied
