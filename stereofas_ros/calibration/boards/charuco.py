"""The ChArUco board (OpenCV's ``cv2.aruco``) and its detector; partial views count."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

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
from stereofas_ros.calibration.boards.ordering import jacobian_at
from stereofas_ros.calibration.boards.saddle import refine_saddle
from stereofas_ros.errors import CalibrationError

CHARUCO_METHODS = ('opencv', 'upsampled')
"""The ChArUco detectors (see :meth:`CharucoBoard.detect`)."""

_ARUCO_DICTS = {name[5:]: getattr(cv2.aruco, name) for name in dir(cv2.aruco)
                if name.startswith('DICT_')} if hasattr(cv2, 'aruco') else {}


@dataclass(frozen=True)
class CharucoBoard:
    """A ChArUco board of ``squares_x`` x ``squares_y`` squares (OpenCV's size), squares of
    ``square_m``, markers of ``marker_m`` from ``dictionary`` (e.g. '4X4_50', OpenCV's
    ``DICT_4X4_50``). The chessboard corners (ids 0 .. (sx-1)(sy-1)-1, row by row, the first
    one square from the top-left corner) are the object points; any subset of at least
    ``min_corners`` non-collinear corners is a view. ``legacy``: the pre-4.6 layout."""

    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str = '4X4_50'
    margin_m: float | None = None
    min_corners: int = 8
    legacy: bool = False

    def __post_init__(self) -> None:
        if not _ARUCO_DICTS:
            raise CalibrationError('expected cv2.aruco (OpenCV >= 4.7) for ChArUco, got none')
        if self.squares_x < 3 or self.squares_y < 3:
            raise CalibrationError(
                f'expected at least 3x3 squares, got {self.squares_x}x{self.squares_y}'
            )
        if not 0 < self.marker_m < self.square_m:
            raise CalibrationError(
                f'expected 0 < marker size < square size {self.square_m:g}, got {self.marker_m:g}'
            )
        if self.dictionary.upper().removeprefix('DICT_') not in _ARUCO_DICTS:
            raise CalibrationError(
                f'expected an ArUco dictionary in {sorted(_ARUCO_DICTS)}, got {self.dictionary!r}'
            )
        n_markers = (self.squares_x * self.squares_y) // 2
        if n_markers > self._cv_dictionary.bytesList.shape[0]:
            raise CalibrationError(
                f'expected a dictionary with at least {n_markers} markers, got'
                f' {self.dictionary} with {self._cv_dictionary.bytesList.shape[0]}'
            )

    @property
    def methods(self) -> tuple[str, ...]:
        """The names of the detectors :meth:`detect` chooses among."""
        return CHARUCO_METHODS

    @property
    def kind(self) -> BoardKind:
        return BoardKind.CHARUCO

    @property
    def spacing_m(self) -> float:
        return self.square_m

    @property
    def margin(self) -> float:
        return self.margin_m if self.margin_m is not None else 0.5 * self.square_m

    @functools.cached_property
    def _cv_dictionary(self) -> Any:  # cv2.aruco.Dictionary
        return cv2.aruco.getPredefinedDictionary(
            _ARUCO_DICTS[self.dictionary.upper().removeprefix('DICT_')]
        )

    @functools.cached_property
    def cv_board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard``."""
        b = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m,
                                   self.marker_m, self._cv_dictionary)
        b.setLegacyPattern(self.legacy)
        return b

    @functools.cached_property
    def _detectors(self) -> list[tuple[str, Any, int]]:
        """(method, cv2.aruco.CharucoDetector, upsampling) tried by :meth:`detect`:
        ``opencv``, OpenCV's detector with its default parameters on the image, and
        ``upsampled``, OpenCV's marker detector with sub-pixel marker corners on the image
        and on the image upsampled 2x and 3x. A tilted board's marker cells are
        ~1.5-2 px at 0.5 m on the paper's rig (a 15 mm 4x4 marker is 6 cells): too few for
        the contour approximation and the bit sampling, so most markers of the far side
        are missed and the corners between them (each needs two adjacent markers) are
        lost. Corners next to a single marker (``minMarkers = 1``) or recovered from the
        board's layout (``tryRefineMarkers``) are not used: on the far side of a
        foreshortened view their saddles are within reach of the marker bits and are off
        by 0.1-0.2 px."""
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.perspectiveRemovePixelPerCell = 8  # decodes small, foreshortened markers
        return [('opencv', cv2.aruco.CharucoDetector(self.cv_board), 1)] + [
            ('upsampled', cv2.aruco.CharucoDetector(self.cv_board, cv2.aruco.CharucoParameters(),
                                                    params), up) for up in (1, 2, 3)]

    def object_points(self) -> np.ndarray:
        """((sx - 1) (sy - 1), 3) float32 chessboard corners by id, metres."""
        return np.asarray(self.cv_board.getChessboardCorners(), np.float32).reshape(-1, 3)

    def pattern_extent(self) -> tuple[float, float, float, float]:
        return (0.0, 0.0, self.squares_x * self.square_m, self.squares_y * self.square_m)

    def extent(self) -> tuple[float, float, float, float]:
        x0, y0, x1, y1 = self.pattern_extent()
        m = self.margin
        return (x0 - m, y0 - m, x1 + m, y1 + m)

    @functools.cached_property
    def _texture(self) -> tuple[np.ndarray, int]:
        """(ink texture (H, W) float32, texels per square); square edges fall on texels."""
        per = 240
        img = self.cv_board.generateImage((self.squares_x * per, self.squares_y * per),
                                          marginSize=0, borderBits=1)
        tex = (img < 128).astype(np.float32)
        tex.setflags(write=False)
        return tex, per

    def ink(self, x: np.ndarray, y: np.ndarray, fp: Footprint | None = None) -> np.ndarray:
        """Ink coverage in [0, 1]: the squares analytically (see :meth:`CircleGridBoard.ink`),
        the markers from OpenCV's own drawing of the board (point samples of a texture)."""
        tex, per = self._texture
        s = self.square_m
        parity = 0 if tex[per // 2, per // 2] > 0.5 else 1  # square (0, 0) black?
        cov = checker_coverage(x, y, fp, s, (1, self.squares_x - 1), (1, self.squares_y - 1),
                       (0.0, 0.0, self.squares_x * s, self.squares_y * s), parity)
        sf = np.float32(s)
        a = np.floor(x / sf)
        b = np.floor(y / sf)
        gap = np.float32(0.5 * (s - self.marker_m))
        lx = x - a * sf
        ly = y - b * sf
        white = np.mod(a + b, 2) != parity
        in_marker = (white & (lx > gap) & (lx < sf - gap) & (ly > gap) & (ly < sf - gap)
                     & (a >= 0) & (b >= 0) & (a < self.squares_x) & (b < self.squares_y))
        scale = np.float32(per / s)
        ixc = np.clip(np.floor(x * scale), 0, tex.shape[1] - 1).astype(np.intp)
        iyc = np.clip(np.floor(y * scale), 0, tex.shape[0] - 1).astype(np.intp)
        return np.where(in_marker, tex[iyc, ixc], cov)

    def _corners(self, g: np.ndarray, gray: np.ndarray,
                 detector: cv2.aruco.CharucoDetector, up: int
                 ) -> tuple[np.ndarray, np.ndarray, int]:
        """(ids (K,) int32, points (K, 2) float32 refined to the saddle points, markers seen)
        of one detector on ``g`` (uint8) upsampled ``up`` times; ``gray`` is the float image
        the corners are refined on."""
        img = g if up == 1 else cv2.resize(g, None, fx=up, fy=up,
                                           interpolation=cv2.INTER_CUBIC)
        none = (np.zeros(0, np.int32), np.zeros((0, 2), np.float32))
        try:
            corners, ids, _, marker_ids = detector.detectBoard(img)
        except cv2.error:
            return (*none, 0)
        n_markers = 0 if marker_ids is None else len(marker_ids)
        if ids is None or corners is None or len(ids) == 0:
            return (*none, n_markers)
        ids = ids.reshape(-1).astype(np.int32)
        # pixel centres: x_up = up (x + 0.5) - 0.5
        pts = ((corners.reshape(-1, 2).astype(np.float64) + 0.5) / up - 0.5).astype(np.float32)
        order = np.argsort(ids)
        ids, pts = ids[order], pts[order]
        # Saddle refinement. Around a ChArUco corner the pattern is centrally symmetric out
        # to the markers' first (black border) cells, so the window may reach that far
        # (Chebyshev distance gap + one cell, at the most foreshortened scale of the view)
        # less the blur's reach.
        obj = self.object_points()[ids].astype(np.float64)
        H = None
        if len(ids) >= 4:
            H, _ = cv2.findHomography(obj[:, :2], pts.astype(np.float64), 0)
        px_per_m = float('nan')
        if H is not None and np.all(np.isfinite(H)):
            with np.errstate(all='ignore'):
                jac = np.array([jacobian_at(H, q) for q in obj[:, :2]])
            if np.all(np.isfinite(jac)):
                px_per_m = float(np.percentile(np.linalg.svd(jac, compute_uv=False)[:, 1], 10))
        if math.isfinite(px_per_m) and px_per_m > 0:
            cell = self.marker_m / (self._cv_dictionary.markerSize + 2)
            sym_px = (0.5 * (self.square_m - self.marker_m) + cell) * px_per_m
            sigma = float(np.clip(0.05 * self.square_m * px_per_m, 1.0, 1.5))
            # the square window's corners reach sqrt(2) radius
            radius = int(np.clip(np.floor((sym_px - 2.0 * sigma) / math.sqrt(2.0)), 1, 3))
            refined, conv = refine_saddle(gray, pts, radius, sigma, max_shift=1.0)
            pts, ids = refined[conv], ids[conv]
            # a corner off the view's homography by 0.3 square is a wrong one
            if len(ids) >= 4:
                obj_xy = self.object_points()[ids, :2].astype(np.float64)
                H, _ = cv2.findHomography(obj_xy, pts.astype(np.float64), 0)
                if H is not None and np.all(np.isfinite(H)):
                    fit = cv2.perspectiveTransform(obj_xy.reshape(-1, 1, 2), H).reshape(-1, 2)
                    good = (np.linalg.norm(fit - pts, axis=1)
                            < 0.3 * self.square_m * px_per_m)
                    pts, ids = pts[good], ids[good]
        return ids, pts, n_markers

    def detect(self, image: np.ndarray, methods: Sequence[str] | None = None) -> Detection:
        """ArUco markers, then the interpolated and sub-pixel refined ChArUco corners.

        The detectors of ``_detectors`` (``methods``, default all of
        :data:`CHARUCO_METHODS`) are tried (``upsampled``: the image and its 2x and 3x
        upsamplings until one decodes every marker); the corners are refined to the saddle
        points, and of the answers the one with the most corners is kept, of equal counts
        the one whose corners fit a homography best."""
        run = check_methods(methods, CHARUCO_METHODS)
        g = to_gray_u8(image)
        h, w = g.shape
        gray = to_gray_float(image)
        found: list[Candidate] = []
        seen = {m: 0 for m in run}
        total = len(self.cv_board.getIds())
        for method, detector, up in self._detectors:
            if method not in run or seen[method] == total:
                continue  # every marker decoded: upsampling finds no more
            i, p, m = self._corners(g, gray, detector, up)
            seen[method] = max(seen[method], m)
            if len(i):
                found.append(make_candidate(method, self.object_points()[i, :2], p, i))
        best = best_candidate(found)
        if best is None:
            return Detection.failed(
                f'board not found: {max(seen.values())} markers and no ChArUco corners',
                (w, h))
        ids, pts = best.ids, best.points
        if len(ids) < self.min_corners:
            return Detection.failed(
                f'partial: {len(ids)} ChArUco corners, expected at least {self.min_corners}',
                (w, h))
        if self.cv_board.checkCharucoCornersCollinear(ids.reshape(-1, 1)):
            return Detection.failed('partial: the ChArUco corners found are collinear', (w, h))
        return Detection(True, pts, self.object_points()[ids], ids, '', (w, h), best.method)
