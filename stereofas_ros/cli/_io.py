"""Image file helpers shared by the CLI commands (clear errors naming the file)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.errors import ImageFormatError


def read_image(path: str | Path, *, color: bool = False, dtype=None, what: str = 'image'
               ) -> np.ndarray:
    """Read a PNG/JPEG; ``color`` gives (H, W, 3) RGB uint8, else the stored grey image."""
    p = Path(path)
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
    """Write a PNG (16-bit kept); ``rgb`` images are (H, W, 3|4) in R, G, B(, A) order."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    out = img
    if rgb:
        out = cv2.cvtColor(img, cv2.COLOR_RGB2BGR if img.shape[2] == 3 else cv2.COLOR_RGBA2BGRA)
    if not cv2.imwrite(str(p), out):
        raise ImageFormatError(f'expected to write {p}, got a failure from OpenCV')
    return p
