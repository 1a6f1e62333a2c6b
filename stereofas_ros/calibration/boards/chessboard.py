"""The chessboard board and its detector (OpenCV's, then saddle-point refinement)."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from stereofas_ros.calibration.boards.antialias import Footprint, checker_coverage
from stereofas_ros.calibration.boards.base import BoardKind, Detection, to_gray_float, to_gray_u8
from stereofas_ros.calibration.boards.candidates import (
    Candidate,
    best_candidate,
    check_methods,
    make_candidate,
)
from stereofas_ros.calibration.boards.ordering import (
    canonical_order,
    grid_symmetries,
    neighbour_spacing_px,
)
from stereofas_ros.calibration.boards.saddle import refine_saddle
from stereofas_ros.errors import CalibrationError

CHESSBOARD_METHODS = ('sb', 'classic')
"""The chessboard detectors (see :meth:`ChessboardBoard.detect`)."""


@dataclass(frozen=True)
class ChessboardBoard:
    """A chessboard of ``cols`` x ``rows`` inner corners (OpenCV's pattern size), squares of
    ``square_m``; (cols + 1) x (rows + 1) squares, the corner squares black, and a white
    margin of ``margin_m`` (default one square)."""

    cols: int
    rows: int
    square_m: float
    margin_m: float | None = None

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise CalibrationError(
                f'expected at least 2x2 inner corners, got {self.cols}x{self.rows}'
            )
        if not (self.square_m > 0 and math.isfinite(self.square_m)):
            raise CalibrationError(f'expected a positive square size, got {self.square_m}')

    @property
    def methods(self) -> tuple[str, ...]:
        """The names of the detectors :meth:`detect` chooses among."""
        return CHESSBOARD_METHODS

    @property
    def kind(self) -> BoardKind:
        return BoardKind.CHESSBOARD

    @property
    def pattern_size(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    @property
    def spacing_m(self) -> float:
        return self.square_m

    @property
    def margin(self) -> float:
        return self.margin_m if self.margin_m is not None else self.square_m

    def object_points(self) -> np.ndarray:
        """(cols * rows, 3) float32 inner corners, row by row, metres."""
        i, j = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing='ij')
        return np.stack([j.ravel() * self.square_m, i.ravel() * self.square_m,
                         np.zeros(i.size)], axis=1).astype(np.float32)

    def pattern_extent(self) -> tuple[float, float, float, float]:
        s = self.square_m
        return (-s, -s, self.cols * s, self.rows * s)

    def extent(self) -> tuple[float, float, float, float]:
        x0, y0, x1, y1 = self.pattern_extent()
        m = self.margin
        return (x0 - m, y0 - m, x1 + m, y1 + m)

    def ink(self, x: np.ndarray, y: np.ndarray, fp: Footprint | None = None) -> np.ndarray:
        """Ink coverage in [0, 1] (see :meth:`CircleGridBoard.ink`)."""
        s = self.square_m
        return checker_coverage(x, y, fp, s, (0, self.cols - 1), (0, self.rows - 1),
                        (-s, -s, self.cols * s, self.rows * s), black_parity=0)

    @functools.cached_property
    def _symmetries(self) -> list[np.ndarray]:
        return grid_symmetries(self.object_points()[:, :2].astype(np.float64))

    def _classic(self, g: np.ndarray, fast_check: bool) -> np.ndarray | None:
        """OpenCV's classic detector and ``cornerSubPix``: (N, 2) float32 or None. With
        ``fast_check`` it rejects an image without a board in ~5 ms instead of ~300."""
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        if fast_check:
            flags |= cv2.CALIB_CB_FAST_CHECK
        ok, c = cv2.findChessboardCorners(g, self.pattern_size, flags=flags)
        if not ok or c is None or len(c) != self.cols * self.rows:
            return None
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
        c = cv2.cornerSubPix(g, c.astype(np.float32), (5, 5), (-1, -1), crit)
        return c.reshape(-1, 2)

    def _sb(self, g: np.ndarray) -> np.ndarray | None:
        """OpenCV's sector-based detector (``findChessboardCornersSB``, ~50 ms, copes with
        blur and noise): (N, 2) float32 or None."""
        try:
            ok, c = cv2.findChessboardCornersSB(g, self.pattern_size,
                                                flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        except cv2.error:
            return None
        if not ok or c is None or len(c) != self.cols * self.rows:
            return None
        return c.reshape(-1, 2).astype(np.float32)

    def detect(self, image: np.ndarray, methods: Sequence[str] | None = None) -> Detection:
        """OpenCV's detectors (``methods``, default all of :data:`CHESSBOARD_METHODS`):
        ``sb`` (``findChessboardCornersSB``) and ``classic`` (``findChessboardCorners`` +
        ``cornerSubPix``; its slow full search only when nothing else found the board). Of
        the corners found (labelled canonically) the set that fits a homography best is
        kept, and every corner refined to the saddle point of the blurred image
        (:func:`refine_saddle`). image: grey / RGB uint8, uint16 or float."""
        run = check_methods(methods, CHESSBOARD_METHODS)
        g = to_gray_u8(image)
        h, w = g.shape
        obj = self.object_points()
        n = self.cols * self.rows
        found: list[Candidate] = []

        def add(method: str, corners: np.ndarray | None) -> None:
            pts = None if corners is None else canonical_order(obj[:, :2], corners,
                                                               self._symmetries)
            if pts is not None:
                found.append(make_candidate(method, obj[:, :2], pts))

        if 'sb' in run:
            add('sb', self._sb(g))
        if 'classic' in run:
            add('classic', self._classic(g, fast_check=True))
            if not found:
                add('classic', self._classic(g, fast_check=False))
        best = best_candidate(found)
        if best is None:
            return Detection.failed(
                f'board not found: no {self.cols}x{self.rows} chessboard in the image', (w, h)
            )
        pts = best.points
        sq = neighbour_spacing_px(pts)
        refined, conv = refine_saddle(to_gray_float(image), pts,
                                      radius=int(np.clip(0.12 * sq, 2, 4)),
                                      sigma=float(np.clip(0.05 * sq, 1.0, 2.0)))
        pts = np.where(conv[:, None], refined, pts)
        return Detection(True, pts.astype(np.float32), obj, np.arange(n, dtype=np.int32), '',
                         (w, h), best.method)
