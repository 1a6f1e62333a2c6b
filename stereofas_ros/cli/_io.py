"""File helpers shared by the CLI commands (clear errors naming the file): images read and
written, and the one rule for outputs — every output is checked before any work (an existing
one refused unless ``--force``, a regular file where its folder should be refused) and
written to a temporary name renamed at the end, so a failure leaves no partial output."""

from __future__ import annotations

import argparse
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.errors import ImageFormatError, StereofasError
from stereofas_ros.files import atomic_output, check_new_output


def add_force(p: argparse.ArgumentParser) -> None:
    p.add_argument('--force', action='store_true', help='replace existing outputs')


def check_outputs(paths: Iterable[str | Path | None], force: bool) -> None:
    """Refuse before any work: an existing output without ``force``, a file on the way to
    one, the same path twice."""
    seen: set[Path] = set()
    for path in paths:
        if path is None:
            continue
        p = Path(path)
        if p.resolve() in seen:
            raise StereofasError(f'expected different output paths, got {p} twice')
        seen.add(p.resolve())
        check_new_output(p, force)


def read_image(path: str | Path, *, color: bool = False, dtype=None, what: str = 'image'
               ) -> np.ndarray:
    """Read a PNG/JPEG; ``color`` gives (H, W, 3) RGB uint8, else the stored grey image."""
    p = Path(path)
    if p.is_dir():
        raise ImageFormatError(f'expected a {what} file, got a folder at {p}')
    if not p.is_file():
        raise ImageFormatError(f'expected a {what} file, got no file at {p}')
    img = cv2.imread(str(p), cv2.IMREAD_COLOR if color else cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageFormatError(f'expected a readable {what} image, got {p}')
    if color:
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if dtype is not None and img.dtype != dtype:
        raise ImageFormatError(f'expected a {np.dtype(dtype).name} {what} in {p}, got'
                               f' {img.dtype.name}')
    return img


def write_image(path: str | Path, img: np.ndarray, *, rgb: bool = False) -> Path:
    """Write a PNG (16-bit kept) atomically; ``rgb`` images are (H, W, 3|4) in R, G, B(, A)
    order."""
    p = Path(path)
    out = img
    if rgb:
        out = cv2.cvtColor(img, cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
    with atomic_output(p, suffix=p.suffix or '.png') as tmp:
        if not cv2.imwrite(str(tmp), out):
            raise ImageFormatError(f'expected to write {p}, got a failure from OpenCV')
    return p


def write_npy(path: str | Path, array: np.ndarray) -> Path:
    """Write a .npy atomically."""
    p = Path(path)
    with atomic_output(p) as tmp:
        with open(tmp, 'wb') as f:
            np.save(f, array)
    return p
