"""Reading and writing files safely: bounded text reads with one clear error, atomic
replacement with a ``.bak`` of the previous file, outputs refused when they exist, private
folders. Every module that reads a YAML or writes a calibration, a session file, a report or
an output uses these.

No write here follows a symlink: the temporary file is created with ``O_CREAT | O_EXCL``
(mkstemp), a ``.bak`` with ``O_EXCL | O_NOFOLLOW`` after removing a stale one (a symlink is
unlinked, never written through), and a symlink where the file itself goes is refused.
"""

from __future__ import annotations

import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from stereofas_ros.contract import DIR_MODE, MAX_TEXT_FILE_BYTES
from stereofas_ros.errors import StereofasError


class UnsafePathError(StereofasError, OSError):
    """A write would follow a symlink or replace something that is not a regular file."""


def read_text_file(path: str | os.PathLike[str], what: str = 'text',
                   limit: int = MAX_TEXT_FILE_BYTES,
                   error: type[StereofasError] = StereofasError) -> str:
    """The UTF-8 text of a small file (a YAML), or one ``error`` naming the file: no file, a
    folder, not readable, over ``limit`` bytes (checked before reading), not UTF-8."""
    p = Path(path)
    try:
        st = p.stat()
        if stat.S_ISDIR(st.st_mode):
            raise error(f'expected a {what} file, got a folder at {p}')
        if st.st_size > limit:
            raise error(f'expected a {what} file of at most {limit} bytes, got {st.st_size}'
                        f' bytes at {p}')
        with open(p, 'rb') as f:
            data = f.read(limit + 1)
    except FileNotFoundError:
        raise error(f'expected a readable {what} file, got no file at {p}') from None
    except OSError as exc:
        raise error(f'expected a readable {what} file at {p}, got: {exc.strerror or exc}'
                    ) from None
    if len(data) > limit:  # grew since stat, or a device
        raise error(f'expected a {what} file of at most {limit} bytes, got more at {p}')
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise error(f'expected UTF-8 text in {p}, got byte 0x{data[exc.start]:02x} at offset'
                    f' {exc.start}') from None


def yaml_problem(exc: Exception) -> str:
    """A YAML parser error in one line: the problem and where (PyYAML's own text spans
    several lines with a caret under the place)."""
    problem = getattr(exc, 'problem', None)
    mark = getattr(exc, 'problem_mark', None)
    if problem and mark is not None:
        return f'{problem} at line {mark.line + 1}, column {mark.column + 1}'
    return ' '.join(str(exc).split())


def _refuse_special(p: Path) -> None:
    """Refuse to replace a symlink or anything but a regular file at ``p``."""
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        return
    if stat.S_ISLNK(st.st_mode):
        raise UnsafePathError(f'expected a regular file or nothing at {p}, got a symlink'
                              ' (not followed)')
    if not stat.S_ISREG(st.st_mode):
        kind = 'a folder' if stat.S_ISDIR(st.st_mode) else 'a special file'
        raise UnsafePathError(f'expected a regular file or nothing at {p}, got {kind}')


def backup_copy(p: Path) -> Path:
    """Copy ``p`` to ``p.bak`` without following a symlink at either name: a stale ``.bak``
    (file or symlink) is unlinked first, the copy is made with ``O_EXCL | O_NOFOLLOW``."""
    bak = p.with_name(p.name + '.bak')
    try:
        st = os.lstat(bak)
        if stat.S_ISDIR(st.st_mode):
            raise UnsafePathError(f'expected a file or nothing at {bak}, got a folder')
        os.unlink(bak)  # a symlink is removed, never written through
    except FileNotFoundError:
        pass
    src = os.open(p, os.O_RDONLY | os.O_NOFOLLOW)
    try:
        dst = os.open(bak, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW,
                      stat.S_IMODE(os.fstat(src).st_mode))
        with os.fdopen(dst, 'wb') as out, os.fdopen(src, 'rb', closefd=False) as inp:
            shutil.copyfileobj(inp, out)
    finally:
        os.close(src)
    shutil.copystat(p, bak, follow_symlinks=False)
    return bak


def atomic_write_text(path: str | os.PathLike[str], text: str, mode: int = 0o644,
                      backup: bool = True) -> Path:
    """Write ``text`` to ``path`` atomically; keep a previous file as ``path.bak``."""
    return atomic_write_bytes(path, text.encode('utf-8'), mode=mode, backup=backup)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, mode: int = 0o644,
                       backup: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically; keep a previous file as ``path.bak``. A symlink
    (or a folder) at ``path`` is refused with :class:`UnsafePathError`."""
    with atomic_output(path, mode=mode, backup=backup) as tmp:
        with open(tmp, 'wb') as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return Path(path)


@contextmanager
def atomic_output(path: str | os.PathLike[str], mode: int = 0o644, backup: bool = False,
                  suffix: str = '') -> Iterator[Path]:
    """A temporary name beside ``path`` (made with ``O_EXCL``, ``suffix`` kept so that a
    writer that goes by the extension still works) to write the output to; renamed onto
    ``path`` when the block ends without an exception, removed otherwise. ``backup``: keep a
    previous file as ``path.bak``. A symlink or folder at ``path`` is refused."""
    p = Path(path)
    _refuse_special(p)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f'.{p.name}.', suffix=f'.tmp{suffix}', dir=p.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, mode)
        _refuse_special(p)
        if backup and p.exists():
            backup_copy(p)  # copy, not move: p stays in place until replaced
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def check_new_output(path: str | os.PathLike[str], force: bool = False,
                     error: type[StereofasError] = StereofasError) -> Path:
    """Refuse an output that exists (unless ``force``) or whose folder cannot be one (a
    regular file on the way); the same rule for every command."""
    p = Path(path)
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise error(f'expected a folder at {parent} for {p}, got a file')
            break
    if p.is_symlink():
        raise error(f'expected no symlink at {p}, got one (not followed)')
    if p.exists() and not force:
        raise error(f'expected no existing output at {p}, got one (use --force to replace it)')
    return p


def mkdir_private(path: str | os.PathLike[str], exist_ok: bool = False) -> Path:
    """``mkdir`` with mode 0700 whatever the umask; FileExistsError unless ``exist_ok`` (an
    existing folder is then made 0700 too)."""
    p = Path(path)
    try:
        os.mkdir(p, DIR_MODE)
    except FileExistsError:
        if not exist_ok or not p.is_dir() or p.is_symlink():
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
