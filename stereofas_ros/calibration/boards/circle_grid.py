"""The circle (ring) grid board, symmetric or asymmetric, and its detector."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from stereofas_ros.calibration.boards.antialias import POINT_SAMPLE_WIDTH, Footprint, ramp_coverage
from stereofas_ros.calibration.boards.base import BoardKind, Detection, to_gray_float
from stereofas_ros.calibration.boards.candidates import (
    Candidate,
    best_candidate,
    check_methods,
    make_candidate,
)
from stereofas_ros.calibration.boards.circles import (
    circle_candidates,
    correct_eccentricity,
    find_circle_grids,
    opencv_circle_grids,
    snap_to,
)
from stereofas_ros.calibration.boards.lattice import grid_lattice, lattice_grids
from stereofas_ros.calibration.boards.ordering import (
    canonical_order,
    grid_symmetries,
    neighbour_spacing_px,
    row_pair_swap,
)
from stereofas_ros.errors import CalibrationError

CIRCLE_METHODS = ('blobs', 'opencv')
"""The circle-grid detectors (see :meth:`CircleGridBoard.detect`)."""


@dataclass(frozen=True)
class CircleGridBoard:
    """A circle (or ring) grid, OpenCV's pattern size ``cols`` x ``rows``.

    Symmetric: point (row i, col j) at ``(j s, i s)``. Asymmetric (OpenCV's convention, the
    calibration sample's): ``((2 j + i mod 2) s, i s)``, so ``s`` is the row pitch and half the
    distance between circles of one row. radius_m: circle (ring outer) radius, default 0.3 x
    the nearest-neighbour distance. ring: the paper's ring board (an annulus from
    ``inner_radius_m``, default 0.55 x radius, to radius). margin_m: paper beyond the outermost
    circles' centres, default one spacing plus the radius (OpenCV wants a quiet zone).
    correct_bias: the detector removes the perspective bias of the centroids (see
    :func:`correct_eccentricity`), so the points are the images of the circle centres.
    """

    cols: int
    rows: int
    spacing_m: float
    asymmetric: bool = False
    ring: bool = False
    radius_m: float | None = None
    inner_radius_m: float | None = None
    margin_m: float | None = None
    correct_bias: bool = True

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise CalibrationError(f'expected a grid of at least 2x2, got {self.cols}x{self.rows}')
        if not (self.spacing_m > 0 and math.isfinite(self.spacing_m)):
            raise CalibrationError(f'expected a positive spacing, got {self.spacing_m}')
        if self.asymmetric and self.ring:
            raise CalibrationError('expected ring=True only for a symmetric grid, got asymmetric')
        if not 0 < self.radius < 0.5 * self.pitch:
            raise CalibrationError(
                f'expected 0 < radius < {0.5 * self.pitch:g} m (half the circle distance), got'
                f' {self.radius:g}'
            )
        if self.ring and not 0 < self.inner_radius < self.radius:
            raise CalibrationError(
                f'expected 0 < inner radius < radius {self.radius:g}, got {self.inner_radius:g}'
            )

    @property
    def methods(self) -> tuple[str, ...]:
        """The names of the detectors :meth:`detect` chooses among."""
        return CIRCLE_METHODS

    @property
    def kind(self) -> BoardKind:
        return BoardKind.ACIRCLES if self.asymmetric else BoardKind.CIRCLES

    @property
    def pattern_size(self) -> tuple[int, int]:
        return (self.cols, self.rows)

    @property
    def pitch(self) -> float:
        """Distance between nearest circle centres, metres."""
        return self.spacing_m * (math.sqrt(2.0) if self.asymmetric else 1.0)

    @property
    def radius(self) -> float:
        return self.radius_m if self.radius_m is not None else 0.3 * self.pitch

    @property
    def inner_radius(self) -> float:
        return self.inner_radius_m if self.inner_radius_m is not None else 0.55 * self.radius

    @property
    def margin(self) -> float:
        return self.margin_m if self.margin_m is not None else self.spacing_m + self.radius

    def object_points(self) -> np.ndarray:
        """(cols * rows, 3) float32, row by row (OpenCV's order), metres."""
        ii, jj = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing='ij')
        i, j = ii.ravel(), jj.ravel()
        x = (2 * j + i % 2) if self.asymmetric else j
        pts = np.stack([x * self.spacing_m, i * self.spacing_m, 0.0 * i], axis=1)
        return pts.astype(np.float32)

    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the paper, board frame, metres."""
        p = self.object_points()
        m = self.margin
        return (float(p[:, 0].min() - m), float(p[:, 1].min() - m),
                float(p[:, 0].max() + m), float(p[:, 1].max() + m))

    def pattern_extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the ink, metres."""
        p = self.object_points()
        r = self.radius
        return (float(p[:, 0].min() - r), float(p[:, 1].min() - r),
                float(p[:, 0].max() + r), float(p[:, 1].max() + r))

    def ink(self, x: np.ndarray, y: np.ndarray, fp: Footprint | None = None) -> np.ndarray:
        """Ink coverage in [0, 1] at board points ``x``, ``y`` (metres, float32 arrays);
        anti-aliased over the sample footprint ``fp`` (None: a hard 0 / 1 point sample)."""
        s = np.float32(self.spacing_m)
        if self.asymmetric:
            fi = np.floor(y / s)
            d2, cx, cy = self._nearest_in_row(x, y, fi, 0.0)
            dd, px, py = self._nearest_in_row(x, y, fi, 1.0)
            nearer = dd < d2
            d2 = np.where(nearer, dd, d2)
            cx = np.where(nearer, px, cx)
            cy = np.where(nearer, py, cy)
        else:
            cx = np.clip(np.round(x / s), 0, self.cols - 1) * s
            cy = np.clip(np.round(y / s), 0, self.rows - 1) * s
            d2 = (x - cx) ** 2 + (y - cy) ** 2
        rho = np.sqrt(d2)
        w: np.ndarray | np.float32
        if fp is None:
            w = POINT_SAMPLE_WIDTH
        else:
            inv = 1.0 / np.maximum(rho, np.float32(1e-9))
            w = fp.width((x - cx) * inv, (y - cy) * inv)
        cov = ramp_coverage(np.float32(self.radius) - rho, w)
        if self.ring:
            cov *= ramp_coverage(rho - np.float32(self.inner_radius), w)
        return cov

    def _nearest_in_row(self, x: np.ndarray, y: np.ndarray, fi: np.ndarray,
                        di: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(squared distance, centre x, centre y) of the asymmetric grid's circle nearest to
        (x, y) in row ``fi + di`` (``fi``: the row index at or above y, float32 arrays)."""
        s = np.float32(self.spacing_m)
        i = np.clip(fi + di, 0, self.rows - 1)
        off = np.mod(i, 2)
        j = np.clip(np.round((x / s - off) * 0.5), 0, self.cols - 1)
        px, py = (2 * j + off) * s, i * s
        return (x - px) ** 2 + (y - py) ** 2, px, py

    @functools.cached_property
    def _symmetries(self) -> list[np.ndarray]:
        return grid_symmetries(self.object_points()[:, :2].astype(np.float64))

    def _ink_is_dark(self, g: np.ndarray, pts: np.ndarray) -> bool:
        """Whether the rings are darker than the paper: the image at mid-band of every ring
        against the image midway between four circles (through the grid's homography)."""
        obj = self.object_points()[:, :2].astype(np.float64)
        H, _ = cv2.findHomography(obj, pts.astype(np.float64), 0)
        if H is None:
            return True
        r = 0.5 * (self.radius + self.inner_radius)
        a = np.linspace(0, 2 * math.pi, 8, endpoint=False)
        band = (obj[:, None, :] + r * np.stack([np.cos(a), np.sin(a)], axis=1)).reshape(-1, 2)
        s = self.spacing_m
        gap = obj[(obj[:, 0] < obj[:, 0].max()) & (obj[:, 1] < obj[:, 1].max())] + 0.5 * s
        vals = []
        for q in (band, gap):
            uv = cv2.perspectiveTransform(q.reshape(-1, 1, 2), H).reshape(-1, 2)
            vals.append(float(np.median(cv2.remap(
                g, uv[:, 0:1].astype(np.float32), uv[:, 1:2].astype(np.float32),
                cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))))
        return vals[0] < vals[1]

    @functools.cached_property
    def _lattice(self) -> np.ndarray:
        return grid_lattice(self.object_points()[:, :2], self.spacing_m, self.asymmetric)

    def detect(self, image: np.ndarray, methods: Sequence[str] | None = None) -> Detection:
        """Find the grid, dark circles on light paper or light on dark.

        image: (H, W) or (H, W, 3) uint8, (H, W) uint16 or float in [0, 1]. methods: the
        detectors to run (default all, :data:`CIRCLE_METHODS`):

        - ``blobs``: our sub-pixel blob centres (the ink-area centroids, rings: of the
          annulus, made robust to the uneven lighting of IR images by a local
          normalisation), of each polarity and normalisation window until one gives the
          grid, to OpenCV's grid finders on those centres and, if none fits, to the
          lattice finder;
        - ``opencv``: OpenCV's ``findCirclesGrid`` on its own blob detectors (one tuned to
          the image size and OpenCV's default one), both polarities, with and without the
          clustering flag (after ``blobs`` found the board: of that polarity only); its
          centres snapped to our sub-pixel centroids where they agree.

        Every grid found is labelled canonically; of them the one whose centres fit a
        homography best is kept (a ring board seen through its holes only if nothing else
        is found), then corrected for the perspective bias of a tilted circle's centroid
        (``correct_bias``).
        """
        run = check_methods(methods, CIRCLE_METHODS)
        g = to_gray_float(image)
        h, w = g.shape
        size = (w, h)
        n = self.cols * self.rows
        base = min(h, w)
        wins = sorted({max(15, (base // 12) | 1), max(21, (base // 6) | 1)})
        obj = self.object_points()
        obj_xy = obj[:, :2]
        alts = [row_pair_swap(self.cols, self.rows)] if self.asymmetric else []
        found: list[Candidate] = []
        blobs: dict[bool, np.ndarray] = {}
        ink_found = True  # the polarity of the board found without a penalty

        def centres_of(dark_ink: bool, win: int) -> np.ndarray:
            c = circle_candidates(g if dark_ink else 1.0 - g, win, 6.0, 0.5 * h * w / n)
            blobs.setdefault(dark_ink, c)
            return c

        def add(method: str, grid: np.ndarray, dark_ink: bool) -> None:
            pts = canonical_order(obj_xy, grid, self._symmetries, alts)
            if pts is not None:
                nonlocal ink_found
                holes = self.ring and self._ink_is_dark(g, pts) != dark_ink
                found.append(make_candidate(method, obj_xy, pts, penalty=holes))
                ink_found = dark_ink if not holes else ink_found

        def have_board() -> bool:
            return any(not c.penalty for c in found)

        if 'blobs' in run:
            for dark_ink in (True, False):
                for win in wins:
                    centres = centres_of(dark_ink, win)
                    before = len(found)
                    for grid in find_circle_grids(centres, self.pattern_size, self.asymmetric):
                        add('blobs', grid, dark_ink)
                    if len(found) == before:
                        # the same centres give the same points: the lattice finder only
                        # when OpenCV's finders give no grid that fits the board
                        for grid in lattice_grids(centres, self._lattice):
                            add('blobs', grid, dark_ink)
                    if have_board():
                        break  # a wider window's centres are no better (and cost ~30 ms)
                if have_board():
                    break  # the ink is of this polarity
        if 'opencv' in run:
            g8 = np.round(g * 255.0).astype(np.uint8)
            # once our blobs found the board, only its polarity (the other finds no board or
            # a ring board's holes, which never win)
            polarities = [ink for ink in (True, False) if not have_board() or ink == ink_found]
            for dark_ink in polarities:
                for grid in opencv_circle_grids(g8, self.pattern_size, self.asymmetric,
                                                dark_ink):
                    # OpenCV's blob centres snapped to the sub-pixel centroids
                    ours = blobs[dark_ink] if dark_ink in blobs else centres_of(dark_ink, wins[0])
                    add('opencv', snap_to(grid, ours, 0.25 * neighbour_spacing_px(grid)),
                        dark_ink)
        best = best_candidate(found)
        if best is None:
            return Detection.failed(
                f'board not found: no {self.cols}x{self.rows}'
                f' {"asymmetric " if self.asymmetric else ""}'
                f'{"ring" if self.ring else "circle"} grid in the image', size)
        pts = best.points
        if self.correct_bias:
            if best.penalty:  # the holes are discs of the inner radius
                pts = correct_eccentricity(obj_xy, pts, self.inner_radius)
            else:
                pts = correct_eccentricity(obj_xy, pts, self.radius,
                                           self.inner_radius if self.ring else None)
        return Detection(True, pts.astype(np.float32), obj, np.arange(n, dtype=np.int32), '',
                         size, best.method)
