"""The reference speckle image (a flat wall at z0): averaged from frames, written and read
as a 16-bit PNG."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.depth.prefilter import as_float_dn
from stereofas_ros.errors import CalibrationError, ImageFormatError
from stereofas_ros.files import atomic_write_bytes


def build_reference(frames: Sequence[np.ndarray], scale: float = 128.0) -> np.ndarray:
    """Average N speckle frames of the wall at z0 into a (H, W) uint16 reference.

    frames: (H, W) uint8 (or uint16, taken as DN x 256). The result is the mean in 8-bit DN
    times ``scale`` (default 128, as the synthetic camera's and the shipped reference), so
    averaged sub-DN detail survives and values up to 511 DN do not saturate.
    """
    if len(frames) == 0:
        raise CalibrationError('expected at least one frame, got none')
    acc: np.ndarray = np.zeros(as_float_dn(frames[0], 'frame 0').shape, np.float64)
    for i, f in enumerate(frames):
        x = as_float_dn(f, f'frame {i}')
        if x.shape != acc.shape:
            raise ImageFormatError(
                f'expected frames of {acc.shape[1]}x{acc.shape[0]}, got {x.shape[1]}x'
                f'{x.shape[0]} (frame {i})'
            )
        acc += x
    return np.clip(np.rint(acc / len(frames) * scale), 0, 65535).astype(np.uint16)


def save_reference_png(path: str | os.PathLike[str], reference: np.ndarray) -> Path:
    """Write a (H, W) uint16 reference as a 16-bit PNG, atomically (keeps ``.bak``)."""
    ref = np.asarray(reference)
    if ref.ndim != 2 or ref.dtype != np.uint16:
        raise ImageFormatError(
            f'expected a (H, W) uint16 reference, got {ref.dtype} {ref.shape}')
    ok, buf = cv2.imencode('.png', ref)
    if not ok:
        raise CalibrationError(f'expected to encode the reference PNG, got a failure for {path}')
    return atomic_write_bytes(path, buf.tobytes())


def load_reference_png(path: str | os.PathLike[str]) -> np.ndarray:
    """Read a reference PNG as (H, W) uint8 or uint16."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise CalibrationError(f'expected a readable reference image, got {path}')
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.dtype not in (np.uint8, np.uint16):
        raise ImageFormatError(f'expected an 8- or 16-bit reference, got {img.dtype}')
    return img
