"""Choosing among a board's detectors: each detector that finds the board proposes its points
(a :class:`Candidate`), and the one that fits the board's homography best is kept.

A board's detectors are named (``methods``: e.g. ``blobs`` and ``opencv`` for circle grids,
``classic`` and ``sb`` for chessboards); ``detect(image, methods=...)`` runs a subset, so a
benchmark can measure each detector alone and the combination.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from stereofas_ros.calibration.boards.ordering import homography_residual
from stereofas_ros.errors import CalibrationError


@dataclass(frozen=True, eq=False)
class Candidate:
    """One detector's answer: ``points`` (N, 2) float32 in the order of the board points
    ``ids`` (N,) int32, their RMS distance (px) from the homography fitted to the board
    (``residual``), and ``penalty``: a known defect that makes any candidate without it
    preferable (a ring board seen through its holes, i.e. the wrong polarity)."""

    method: str
    points: np.ndarray
    ids: np.ndarray
    residual: float
    penalty: bool = False

    @property
    def key(self) -> tuple[bool, int, float]:
        """The sort key: no penalty first, then the most points, then the smallest residual."""
        res = self.residual if math.isfinite(self.residual) else math.inf
        return (self.penalty, -len(self.ids), res)


def make_candidate(method: str, obj_xy: np.ndarray, points: np.ndarray,
                   ids: np.ndarray | None = None, penalty: bool = False) -> Candidate:
    """A :class:`Candidate` of ``points`` (N, 2) seen at the board points ``obj_xy`` (N, 2,
    metres; ``ids``: their indices in the board, default ``arange(N)``), with its residual."""
    pts = np.asarray(points, np.float32).reshape(-1, 2)
    idx = np.arange(len(pts), dtype=np.int32) if ids is None else np.asarray(ids, np.int32)
    return Candidate(method, pts, idx, homography_residual(obj_xy, pts), penalty)


def best_candidate(candidates: Iterable[Candidate]) -> Candidate | None:
    """The candidate of the smallest :attr:`Candidate.key` (None if there is none)."""
    return min(candidates, key=lambda c: c.key, default=None)


def check_methods(methods: Sequence[str] | None, known: Sequence[str]) -> tuple[str, ...]:
    """The detectors to run: ``methods`` (None: all ``known``), each checked."""
    if methods is None:
        return tuple(known)
    bad = [m for m in methods if m not in known]
    if bad or not methods:
        raise CalibrationError(f'expected detector methods among {list(known)}, got'
                               f' {list(methods)}')
    return tuple(methods)
