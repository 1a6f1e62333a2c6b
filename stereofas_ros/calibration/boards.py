"""Calibration boards: object points, detectors, and an analytic ray-cast renderer.

Board frame: origin at the first object point (the top-left circle centre or inner corner; for
ChArUco the board's outer top-left corner, as OpenCV defines it), x to the right, y down,
z = 0 on the board, metres. A camera looking at the printed side sees x to the right and y
down when the board is upright, so ``T_cam_from_board`` of an upright board is about I.

Boards (frozen dataclasses, each with a pure ``object_points()`` and ``detect(image)``):

- :class:`CircleGridBoard`: symmetric or asymmetric circle grid; ``ring=True`` is the paper's
  ring board (a symmetric grid of rings). Circles and rings are found dark on light *and*
  light on dark, in RGB, grey, and dim / unevenly lit 16-bit 960 nm IR images.
- :class:`ChessboardBoard`: ``cols`` x ``rows`` inner corners (OpenCV's pattern size).
- :class:`CharucoBoard`: ``squares_x`` x ``squares_y`` squares with ArUco markers (OpenCV's
  ``cv2.aruco``, present in opencv-python-headless 5.1's main module); partial views count.

A detector returns a :class:`Detection`: ``ok``, the image points ordered as the object
points it lists, the board point ids (ChArUco) and, when not ok, the ``reason``.

Symmetric patterns (grids, chessboards) look the same after a half turn, so their detectors
order the points for an upright board: the labelling is chosen (among the board's symmetries)
so that the board's +x axis points as nearly as possible to the image's +u and the view is not
mirrored. Boards held with a roll of less than +-45 deg (+-90 deg for non-square grids) are
therefore labelled as their physical points; two cameras of a rig always agree.

Accuracy on rendered 640x480 / 640x400 views (tilts up to 40 deg, blur 0.8-0.9 px, 1 %
noise, uneven IR lighting): circle and ring centres within 0.06 px of the projected centres
(after the perspective-bias correction, :func:`correct_eccentricity`), chessboard and ChArUco
corners within 0.06 px (saddle-point refinement, :func:`refine_saddle`).

The renderer (:func:`render_board`) ray casts every pixel of a :class:`CameraModel` (the
undistorted ray of each pixel centre, so the lens distortion is included), intersects the
ray with the board plane in closed form, and evaluates the board's pattern analytically over
``supersample`` x ``supersample`` sub-pixel boxes per pixel, each box's ink coverage from the
signed distance to the pattern's edges (exact anti-aliasing of edges, no sampling noise;
~10-60 ms for 640x480). :func:`board_pose_sequence` gives varied, non-degenerate poses and
:func:`project_board` the ground-truth image points.
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from stereofas_ros.camera import CameraModel, Extrinsics
from stereofas_ros.errors import CalibrationError, ImageFormatError


class BoardKind(enum.Enum):
    """Board types by their CLI name (``stereofas calibrate --board``)."""

    CIRCLES = 'circles'
    ACIRCLES = 'acircles'
    CHESSBOARD = 'chessboard'
    CHARUCO = 'charuco'


# ------------------------------------------------------------------------------ detection

@dataclass(frozen=True, eq=False)
class Detection:
    """A detector's answer for one image.

    ok: the board was found. points: (N, 2) float32 pixels, ordered as ``object_points``
    (N, 3) float32 metres (the board points seen, z = 0). ids: (N,) int32 indices of those
    points in ``board.object_points()`` (always set when ok; for full-grid boards it is
    ``arange(N)``). reason: why not, when not ok ('board not found', 'partial: ...').
    """

    ok: bool
    points: np.ndarray | None = None
    object_points: np.ndarray | None = None
    ids: np.ndarray | None = None
    reason: str = ''
    image_size: tuple[int, int] | None = None  # (width, height) of the image searched

    @property
    def image_points(self) -> np.ndarray | None:
        return self.points

    @classmethod
    def failed(cls, reason: str, image_size: tuple[int, int] | None = None) -> Detection:
        return cls(False, None, None, None, reason, image_size)

    def __len__(self) -> int:
        return 0 if self.points is None else len(self.points)


def to_gray_float(image: np.ndarray) -> np.ndarray:
    """(H, W) float32 in [0, 1] from a grey / RGB uint8, uint16 or float image.

    uint16 (dim 960 nm IR, any bit depth) is stretched between its 0.1 and 99.9 percentiles;
    3-channel images are taken as RGB (the weights differ from BGR's by little).
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)
        img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    if img.ndim != 2:
        raise ImageFormatError(f'expected a grey (H, W) or RGB (H, W, 3) image, got {img.shape}')
    if img.dtype == np.uint8:
        return img.astype(np.float32) / 255.0
    if img.dtype == np.uint16 or np.issubdtype(img.dtype, np.integer):
        f = img.astype(np.float32)
        lo, hi = np.percentile(f, (0.1, 99.9))
        if hi <= lo:
            return np.zeros(img.shape, np.float32)
        return np.clip((f - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)
    if np.issubdtype(img.dtype, np.floating):
        return np.clip(np.nan_to_num(img.astype(np.float32)), 0.0, 1.0)
    raise ImageFormatError(f'expected a uint8, uint16 or float image, got {img.dtype}')


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey for OpenCV's detectors (see :func:`to_gray_float`)."""
    img = np.asarray(image)
    if img.dtype == np.uint8 and img.ndim == 2:
        return img
    if img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] in (3, 4):
        return cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    return np.round(to_gray_float(img) * 255.0).astype(np.uint8)


def _grid_symmetries(obj_xy: np.ndarray) -> list[np.ndarray]:
    """Index permutations s with obj[s] = g(obj) for the isometries g of the square lattice.

    Includes reflections (detectors may return a mirrored labelling). The identity is first.
    """
    c = 0.5 * (obj_xy.min(axis=0) + obj_xy.max(axis=0))
    p = obj_xy - c
    scale = float(np.max(np.abs(p))) or 1.0
    tol = 1e-4 * scale
    perms: list[np.ndarray] = []
    for k in range(4):
        a = k * math.pi / 2
        rot = np.array([[round(math.cos(a)), -round(math.sin(a))],
                        [round(math.sin(a)), round(math.cos(a))]], np.float64)
        for mirror in (False, True):
            g = rot @ np.diag([-1.0, 1.0]) if mirror else rot
            q = p @ g.T
            d = np.linalg.norm(q[:, None, :] - p[None, :, :], axis=2)
            idx = np.argmin(d, axis=1)
            if np.all(d[np.arange(len(p)), idx] < tol) and len(set(idx.tolist())) == len(p):
                perms.append(idx)
    return perms


def _jacobian_at(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """2x2 Jacobian of the homography ``H`` (board xy -> pixels) at board point ``xy``."""
    x, y = float(xy[0]), float(xy[1])
    w = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    u = (H[0, 0] * x + H[0, 1] * y + H[0, 2]) / w
    v = (H[1, 0] * x + H[1, 1] * y + H[1, 2]) / w
    return np.array([[(H[0, 0] - u * H[2, 0]) / w, (H[0, 1] - u * H[2, 1]) / w],
                     [(H[1, 0] - v * H[2, 0]) / w, (H[1, 1] - v * H[2, 1]) / w]])


def canonical_order(obj_xy: np.ndarray, points: np.ndarray,
                    symmetries: Sequence[np.ndarray],
                    alternatives: Sequence[np.ndarray] = ()) -> np.ndarray | None:
    """Relabel a grid's detected ``points`` (N, 2) for an upright, unmirrored board.

    points[k] is what the detector labelled object point k. Candidate labellings are the
    board's symmetries (and, composed with them, the ``alternatives``: index permutations a
    detector is known to confuse with the truth); a candidate must fit one homography to
    within 0.3 of the point spacing (lens distortion stays far below that, a wrong labelling
    is off by a spacing) and must not be mirrored. Of those, the one whose board +x axis is
    nearest the image's +u wins. Returns the relabelled (N, 2) array, or None.
    """
    best, best_score = None, -np.inf
    obj = np.asarray(obj_xy, np.float64)
    centre = 0.5 * (obj.min(axis=0) + obj.max(axis=0))
    tol = 0.3 * _neighbour_spacing_px(points)
    identity = np.arange(len(points))
    for alt in [identity, *alternatives]:
        base = np.asarray(points)[alt]
        for sym in symmetries:
            cand = base[sym].astype(np.float64)
            H, _ = cv2.findHomography(obj, cand, 0)
            if H is None or not np.all(np.isfinite(H)):
                continue
            fit = cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)
            if np.max(np.linalg.norm(fit - cand, axis=1)) > tol:
                continue
            J = _jacobian_at(H, centre)
            if np.linalg.det(J) <= 0:
                continue
            score = J[0, 0] / (np.hypot(J[0, 0], J[1, 0]) + 1e-12)
            if score > best_score + 1e-9:
                best, best_score = cand.astype(np.float32), score
    return best


def _row_pair_swap(cols: int, rows: int) -> np.ndarray:
    """Labels with rows 0 <-> 1, 2 <-> 3, ... exchanged (OpenCV's asymmetric-grid finder
    sometimes starts on the wrong row of a pair)."""
    order = []
    for i in range(rows):
        src = i + 1 if i % 2 == 0 else i - 1
        src = i if src >= rows else src
        order.extend(range(src * cols, src * cols + cols))
    return np.array(order)


# ------------------------------------------------------------------------- circle finding

def _circle_candidates(g: np.ndarray, win: int, min_area: float, max_area: float,
                       grow: int = 3) -> np.ndarray:
    """Dark blobs of a [0, 1] image; returns (M, 2) float32 sub-pixel centres.

    The image is normalised locally (paper = local max, ink = local min over ``win`` pixels,
    so uneven lighting cancels) to a darkness n (0 paper, 1 ink) and thresholded at half
    contrast. A blob's centre is the first moment of n over the blob grown by ``grow``
    pixels: n is linear in the image, so this is the centroid of the blob's ink area, exact
    for a pixel-integrated (box-filtered) image and unaffected by a symmetric blur, for discs
    and rings alike (a ring's hole has n = 0).
    """
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (win, win))
    hi = cv2.blur(cv2.dilate(g, k), (win, win))
    lo = cv2.blur(cv2.erode(g, k), (win, win))
    contrast = hi - lo
    p1, p99 = np.percentile(g, (1, 99))
    strong = contrast > max(0.25 * float(p99 - p1), 0.04)
    n = (hi - g) / np.maximum(contrast, 1e-6)
    mask = (n > 0.5) & strong
    nlab, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if nlab <= 1:
        return np.zeros((0, 2), np.float32)
    h, wd = g.shape
    x0, y0, bw, bh, area = (stats[:, i] for i in range(5))
    fill = area / np.maximum(bw * bh, 1)
    aspect = np.maximum(bw, bh) / np.maximum(np.minimum(bw, bh), 1)
    keep = ((area >= min_area) & (area <= max_area) & (fill > 0.2) & (aspect < 5)
            & (x0 > grow) & (y0 > grow) & (x0 + bw < wd - grow) & (y0 + bh < h - grow))
    keep[0] = False
    idx = np.nonzero(keep)[0]
    if idx.size == 0:
        return np.zeros((0, 2), np.float32)
    lut = np.where(keep, np.arange(nlab), 0).astype(np.float32)
    kept = lut[lab]
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))
    region = cv2.dilate(kept, disk).astype(np.int64).ravel()
    w = np.clip(n, -0.5, 1.5).astype(np.float64).ravel()
    ys, xs = np.divmod(np.arange(h * wd), wd)
    sw = np.bincount(region, weights=w, minlength=nlab)
    sx = np.bincount(region, weights=w * xs, minlength=nlab)
    sy = np.bincount(region, weights=w * ys, minlength=nlab)
    idx = idx[sw[idx] > 0]
    return np.stack([sx[idx] / sw[idx], sy[idx] / sw[idx]], axis=1).astype(np.float32)


def _conic_centre_area(Hinv: np.ndarray, cx: float, cy: float, r: float
                       ) -> tuple[np.ndarray, float]:
    """Centre (2,) and area of the image of the circle (cx, cy, r) under the homography
    whose inverse is ``Hinv`` (image -> board)."""
    C = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [-cx, -cy, cx * cx + cy * cy - r * r]])
    Ci = Hinv.T @ C @ Hinv
    A, b, c = Ci[:2, :2], Ci[:2, 2], Ci[2, 2]
    centre = -np.linalg.solve(A, b)
    kappa = float(b @ np.linalg.solve(A, b) - c)
    det = float(np.linalg.det(A))
    area = math.pi * abs(kappa) / math.sqrt(abs(det)) if det != 0 else 0.0
    return centre, area


def correct_eccentricity(obj_xy: np.ndarray, points: np.ndarray, radius: float,
                         inner_radius: float | None = None, iterations: int = 3
                         ) -> np.ndarray:
    """Remove the perspective bias of circle (ring) centroids.

    A tilted circle images to an ellipse whose centre is not the image of the circle's
    centre (by ~0.1-0.3 px for typical boards). With the board -> image homography fitted to
    the centroids, each circle's ellipse (a ring: the area centroid of its annulus) is
    predicted, and the predicted offset from the projected centre is subtracted; a few
    iterations converge. Lens distortion only enters through the local fit (second order).

    obj_xy: (N, 2) board points (metres); points: (N, 2) measured centroids (pixels).
    Returns (N, 2) float32 corrected points.
    """
    obj = np.asarray(obj_xy, np.float64)
    meas = np.asarray(points, np.float64)
    cur = meas.copy()
    for _ in range(iterations):
        H, _ = cv2.findHomography(obj, cur, 0)
        if H is None:
            return meas.astype(np.float32)
        Hinv = np.linalg.inv(H)
        proj = cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)
        pred = np.empty_like(proj)
        for k, (cx, cy) in enumerate(obj):
            co, ao = _conic_centre_area(Hinv, cx, cy, radius)
            if inner_radius:
                ci, ai = _conic_centre_area(Hinv, cx, cy, inner_radius)
                co = (ao * co - ai * ci) / (ao - ai) if ao > ai else co
            pred[k] = co
        cur = meas - (pred - proj)
    return cur.astype(np.float32)


def _find_grid(centres: np.ndarray, size: tuple[int, int], asymmetric: bool) -> np.ndarray | None:
    if len(centres) < size[0] * size[1]:
        return None
    grid = cv2.CALIB_CB_ASYMMETRIC_GRID if asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    params = cv2.CirclesGridFinderParameters()
    # the default grid finder first; the clustering one copes with strong perspective
    for flags in (grid, grid | cv2.CALIB_CB_CLUSTERING):
        try:
            ok, found = cv2.findCirclesGrid(centres.reshape(-1, 1, 2), size, flags, None,
                                            params)
        except cv2.error:
            continue
        if ok and found is not None and len(found) == size[0] * size[1]:
            return found.reshape(-1, 2).astype(np.float32)
    return None


def refine_saddle(gray: np.ndarray, points: np.ndarray, radius: int = 3, sigma: float = 1.5,
                  iterations: int = 20, max_shift: float = 2.0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel chessboard corners as the saddle points of the blurred image.

    An X-junction is centrally symmetric, so after an isotropic blur (``sigma`` px) the image
    has a saddle exactly at the corner, whatever the angle between the edges (perspective).
    A quadratic is fitted to the (2 radius + 1)^2 window resampled around the estimate, which
    moves to the quadratic's saddle, until the step is < 1e-4 px. ~0.02 px on clean renders,
    ~0.05 px at 1 % noise (OpenCV's ``findChessboardCornersSB`` / ``cornerSubPix``: 0.1-0.6 px
    on the same images). gray: (H, W) float; points: (N, 2). Returns the refined (N, 2)
    float32 points and an (N,) bool mask of those that converged within ``max_shift`` px.
    """
    gb = cv2.GaussianBlur(np.asarray(gray, np.float32), (0, 0), sigma)
    r = np.arange(-radius, radius + 1, dtype=np.float64)
    yy, xx = (a.ravel() for a in np.meshgrid(r, r, indexing='ij'))
    design = np.stack([xx * xx, xx * yy, yy * yy, xx, yy, np.ones_like(xx)], axis=1)
    pinv = np.linalg.pinv(design)
    start = np.asarray(points, np.float64).reshape(-1, 2)
    cur = start.copy()
    ok = np.ones(len(cur), bool)
    for _ in range(iterations):
        mx = (cur[:, 0:1] + xx[None, :]).astype(np.float32)
        my = (cur[:, 1:2] + yy[None, :]).astype(np.float32)
        vals = cv2.remap(gb, mx, my, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        a, b, c, d, e = (vals @ pinv[i] for i in range(5))
        det = 4.0 * a * c - b * b
        saddle = det < 0
        with np.errstate(divide='ignore', invalid='ignore'):
            step = np.stack([(b * e - 2.0 * c * d) / det, (b * d - 2.0 * a * e) / det], axis=1)
        step[~saddle | ~np.all(np.isfinite(step), axis=1)] = 0.0
        ok &= saddle
        step = np.clip(step, -0.5, 0.5)
        cur += step
        if np.max(np.abs(step), initial=0.0) < 1e-4:
            break
    ok &= np.all(np.abs(cur - start) <= max_shift, axis=1)
    return cur.astype(np.float32), ok


def _neighbour_spacing_px(points: np.ndarray) -> float:
    """Median distance from each point to its nearest neighbour (pixels)."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))


# ---------------------------------------------------------------- analytic anti-aliasing

@dataclass(frozen=True, eq=False)
class Footprint:
    """Per-pixel Jacobian of the pixel -> board map (metres per pixel) and the sample size
    ``h`` (pixels) over which a pattern is box-filtered."""

    dxu: np.ndarray
    dxv: np.ndarray
    dyu: np.ndarray
    dyv: np.ndarray
    h: float

    def width(self, gx: np.ndarray | float, gy: np.ndarray | float) -> np.ndarray:
        """Ramp width (metres) of an edge with unit board-plane normal (gx, gy): a box of
        ``h`` pixels spans ``h (|df/du| + |df/dv|)`` of the edge's signed distance f."""
        fu = gx * self.dxu + gy * self.dyu
        fv = gx * self.dxv + gy * self.dyv
        return np.float32(self.h) * (np.abs(fu) + np.abs(fv)) + np.float32(1e-12)

    @functools.cached_property
    def wx(self) -> np.ndarray:
        """Ramp width of the lines x = const."""
        return self.width(1.0, 0.0)

    @functools.cached_property
    def wy(self) -> np.ndarray:
        """Ramp width of the lines y = const."""
        return self.width(0.0, 1.0)


_HARD = np.float32(1e-12)  # the ramp width of a point sample


def _ramp(d: np.ndarray, w: np.ndarray | np.float32) -> np.ndarray:
    """Coverage of a sample at signed distance ``d`` inside an edge of ramp width ``w``."""
    r = d / w
    r += np.float32(0.5)
    return np.clip(r, 0.0, 1.0, out=r)


def _band(v: np.ndarray, lo: np.float32, hi: np.float32, w: np.ndarray | np.float32
          ) -> np.ndarray:
    """Coverage of ``lo <= v <= hi`` (an interval much wider than ``w``)."""
    return _ramp(np.minimum(v - lo, hi - v), w)


def _checker(x: np.ndarray, y: np.ndarray, fp: Footprint | None, s: float,
             kx: tuple[int, int], ky: tuple[int, int],
             rect: tuple[float, float, float, float], black_parity: int) -> np.ndarray:
    """Chessboard squares of side ``s``; square (a, b) = (floor(x/s), floor(y/s)) is black
    when ``(a + b) % 2 == black_parity``, inside ``rect``; the inner lines are x = k s for
    k in ``kx`` (inclusive) and likewise y.

    Near a line x = k s the column coverage is ``(1 + tx) / 2`` with ``tx = clip(2 d / w)``
    (d the signed distance), likewise ty; P(a + b even) = (1 + tx ty (-1)^(k + m)) / 2.
    """
    sf = np.float32(s)
    wx, wy = (_HARD, _HARD) if fp is None else (fp.wx, fp.wy)
    k = np.rint(x / sf)
    np.clip(k, kx[0], kx[1], out=k)
    m = np.rint(y / sf)
    np.clip(m, ky[0], ky[1], out=m)
    tx = (x - k * sf) / (np.float32(0.5) * wx)
    np.clip(tx, -1.0, 1.0, out=tx)
    ty = (y - m * sf) / (np.float32(0.5) * wy)
    np.clip(ty, -1.0, 1.0, out=ty)
    odd = ((k.astype(np.int32) + m.astype(np.int32)) & 1).astype(np.float32)
    sign = np.float32(1.0) - np.float32(2.0) * odd
    if black_parity:
        sign = -sign
    black = tx * ty
    black *= sign
    black += np.float32(1.0)
    black *= np.float32(0.5)
    x0, y0, x1, y1 = (np.float32(v) for v in rect)
    black *= _band(x, x0, x1, wx)
    black *= _band(y, y0, y1, wy)
    return black


# ---------------------------------------------------------------------------------- boards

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
        i, j = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing='ij')
        i, j = i.ravel(), j.ravel()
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
            d2 = cx = cy = None
            fi = np.floor(y / s)
            for di in (0.0, 1.0):
                i = np.clip(fi + di, 0, self.rows - 1)
                off = np.mod(i, 2)
                j = np.clip(np.round((x / s - off) * 0.5), 0, self.cols - 1)
                px, py = (2 * j + off) * s, i * s
                dd = (x - px) ** 2 + (y - py) ** 2
                if d2 is None:
                    d2, cx, cy = dd, px, py
                else:
                    nearer = dd < d2
                    d2 = np.where(nearer, dd, d2)
                    cx = np.where(nearer, px, cx)
                    cy = np.where(nearer, py, cy)
        else:
            cx = np.clip(np.round(x / s), 0, self.cols - 1) * s
            cy = np.clip(np.round(y / s), 0, self.rows - 1) * s
            d2 = (x - cx) ** 2 + (y - cy) ** 2
        rho = np.sqrt(d2)
        if fp is None:
            w = _HARD
        else:
            inv = 1.0 / np.maximum(rho, np.float32(1e-9))
            w = fp.width((x - cx) * inv, (y - cy) * inv)
        cov = _ramp(np.float32(self.radius) - rho, w)
        if self.ring:
            cov *= _ramp(rho - np.float32(self.inner_radius), w)
        return cov

    @functools.cached_property
    def _symmetries(self) -> list[np.ndarray]:
        return _grid_symmetries(self.object_points()[:, :2].astype(np.float64))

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

    def detect(self, image: np.ndarray) -> Detection:
        """Find the grid, dark circles on light paper or light on dark (tried in that order).

        image: (H, W) or (H, W, 3) uint8, (H, W) uint16 or float in [0, 1]. Centres are the
        ink-area centroids of the blobs (rings: of the annulus), made robust to the
        uneven lighting of IR images by a local normalisation, then corrected for the
        perspective bias of a tilted circle's centroid (``correct_bias``).
        """
        g = to_gray_float(image)
        h, w = g.shape
        size = (w, h)
        n = self.cols * self.rows
        min_area = 6.0
        max_area = 0.5 * h * w / n
        base = min(h, w)
        wins = sorted({max(15, (base // 12) | 1), max(21, (base // 6) | 1)})
        obj = self.object_points()
        holes = None  # a ring board's grid found through its holes (the wrong polarity)
        for dark_ink in (True, False):
            polarity = g if dark_ink else 1.0 - g
            for win in wins:
                centres = _circle_candidates(polarity, win, min_area, max_area)
                found = _find_grid(centres, self.pattern_size, self.asymmetric)
                if found is None:
                    continue
                alts = [_row_pair_swap(self.cols, self.rows)] if self.asymmetric else []
                pts = canonical_order(obj[:, :2], found, self._symmetries, alts)
                if pts is None:
                    continue
                if self.ring and self._ink_is_dark(g, pts) != dark_ink:
                    # light rings on dark paper seen as dark holes: try the other polarity
                    holes = pts if holes is None else holes
                    break
                if self.correct_bias:
                    pts = correct_eccentricity(obj[:, :2], pts, self.radius,
                                               self.inner_radius if self.ring else None)
                return Detection(True, pts.astype(np.float32), obj,
                                 np.arange(n, dtype=np.int32), '', size)
        if holes is not None:  # the holes are discs of the inner radius
            if self.correct_bias:
                holes = correct_eccentricity(obj[:, :2], holes, self.inner_radius)
            return Detection(True, holes.astype(np.float32), obj,
                             np.arange(n, dtype=np.int32), '', size)
        return Detection.failed(
            f'board not found: no {self.cols}x{self.rows}'
            f' {"asymmetric " if self.asymmetric else ""}{"ring" if self.ring else "circle"}'
            ' grid in the image', size)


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
        return _checker(x, y, fp, s, (0, self.cols - 1), (0, self.rows - 1),
                        (-s, -s, self.cols * s, self.rows * s), black_parity=0)

    @functools.cached_property
    def _symmetries(self) -> list[np.ndarray]:
        return _grid_symmetries(self.object_points()[:, :2].astype(np.float64))

    def detect(self, image: np.ndarray) -> Detection:
        """OpenCV's classic detector, or ``findChessboardCornersSB`` if that fails, then every
        corner refined to the saddle point of the blurred image (:func:`refine_saddle`).
        image: grey / RGB uint8, uint16 or float."""
        g = to_gray_u8(image)
        h, w = g.shape
        obj = self.object_points()
        n = self.cols * self.rows
        found = None
        # the classic detector is ~1-5 ms (its fast check rejects an image without a board in
        # ~5 ms instead of ~300); the sector-based one (SB, ~50 ms) copes with harder images
        flags = (cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
                 | cv2.CALIB_CB_FAST_CHECK)
        ok, c = cv2.findChessboardCorners(g, self.pattern_size, flags=flags)
        if ok and c is not None and len(c) == n:
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)
            found = cv2.cornerSubPix(g, c.astype(np.float32), (5, 5), (-1, -1), crit)
            found = found.reshape(-1, 2)
        else:
            flags = cv2.CALIB_CB_NORMALIZE_IMAGE
            try:
                ok, c = cv2.findChessboardCornersSB(g, self.pattern_size, flags=flags)
            except cv2.error:
                ok, c = False, None
            if ok and c is not None and len(c) == n:
                found = c.reshape(-1, 2)
        if found is None:
            return Detection.failed(
                f'board not found: no {self.cols}x{self.rows} chessboard in the image', (w, h)
            )
        pts = canonical_order(obj[:, :2], found.astype(np.float32), self._symmetries)
        if pts is None:
            return Detection.failed(
                'board not found: the corners found fit no unmirrored view of the board', (w, h))
        sq = _neighbour_spacing_px(pts)
        refined, conv = refine_saddle(to_gray_float(image), pts,
                                      radius=int(np.clip(0.12 * sq, 2, 4)),
                                      sigma=float(np.clip(0.05 * sq, 1.0, 2.0)))
        pts = np.where(conv[:, None], refined, pts)
        return Detection(True, pts.astype(np.float32), obj, np.arange(n, dtype=np.int32), '',
                         (w, h))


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
    def kind(self) -> BoardKind:
        return BoardKind.CHARUCO

    @property
    def spacing_m(self) -> float:
        return self.square_m

    @property
    def margin(self) -> float:
        return self.margin_m if self.margin_m is not None else 0.5 * self.square_m

    @functools.cached_property
    def _cv_dictionary(self):
        return cv2.aruco.getPredefinedDictionary(
            _ARUCO_DICTS[self.dictionary.upper().removeprefix('DICT_')]
        )

    @functools.cached_property
    def cv_board(self):
        """The ``cv2.aruco.CharucoBoard``."""
        b = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m,
                                   self.marker_m, self._cv_dictionary)
        b.setLegacyPattern(self.legacy)
        return b

    @functools.cached_property
    def _detector(self):
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.perspectiveRemovePixelPerCell = 8  # decodes small, foreshortened markers
        return cv2.aruco.CharucoDetector(self.cv_board, cv2.aruco.CharucoParameters(), params)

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
        cov = _checker(x, y, fp, s, (1, self.squares_x - 1), (1, self.squares_y - 1),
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

    def detect(self, image: np.ndarray) -> Detection:
        """ArUco markers, then the interpolated and sub-pixel refined ChArUco corners."""
        g = to_gray_u8(image)
        h, w = g.shape
        try:
            corners, ids, _, marker_ids = self._detector.detectBoard(g)
        except cv2.error as exc:
            return Detection.failed(f'board not found: {exc.msg.strip()}', (w, h))
        if ids is None or corners is None or len(ids) == 0:
            n_markers = 0 if marker_ids is None else len(marker_ids)
            return Detection.failed(
                f'board not found: {n_markers} markers and no ChArUco corners', (w, h)
            )
        ids = ids.reshape(-1).astype(np.int32)
        pts = corners.reshape(-1, 2).astype(np.float32)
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
                jac = np.array([_jacobian_at(H, q) for q in obj[:, :2]])
            if np.all(np.isfinite(jac)):
                px_per_m = float(np.percentile(np.linalg.svd(jac, compute_uv=False)[:, 1], 10))
        if math.isfinite(px_per_m) and px_per_m > 0:
            cell = self.marker_m / (self._cv_dictionary.markerSize + 2)
            sym_px = (0.5 * (self.square_m - self.marker_m) + cell) * px_per_m
            sigma = float(np.clip(0.05 * self.square_m * px_per_m, 1.0, 1.5))
            # the square window's corners reach sqrt(2) radius
            radius = int(np.clip(np.floor((sym_px - 2.0 * sigma) / math.sqrt(2.0)), 1, 3))
            refined, conv = refine_saddle(to_gray_float(image), pts, radius, sigma,
                                          max_shift=1.0)
            pts, ids = refined[conv], ids[conv]
        if len(ids) < self.min_corners:
            return Detection.failed(
                f'partial: {len(ids)} ChArUco corners, expected at least {self.min_corners}',
                (w, h))
        if self.cv_board.checkCharucoCornersCollinear(ids.reshape(-1, 1)):
            return Detection.failed('partial: the ChArUco corners found are collinear', (w, h))
        return Detection(True, pts, self.object_points()[ids], ids, '', (w, h))


Board = CircleGridBoard | ChessboardBoard | CharucoBoard


def make_board(kind: str | BoardKind, cols: int, rows: int, spacing_m: float, *,
               marker_m: float | None = None, dictionary: str = '4X4_50',
               ring: bool = False, radius_m: float | None = None,
               inner_radius_m: float | None = None) -> Board:
    """A board from the CLI's words: ``circles|acircles|chessboard|charuco``, OpenCV's
    pattern size (circles per row and column; inner corners; ChArUco squares) and spacing.
    ``ring`` (or an ``inner_radius_m``): the circles are rings (the paper's board)."""
    try:
        k = BoardKind(kind) if isinstance(kind, str) else kind
    except ValueError:
        raise CalibrationError(
            f'expected a board in {[b.value for b in BoardKind]}, got {kind!r}'
        ) from None
    if k is BoardKind.CIRCLES:
        return CircleGridBoard(cols, rows, spacing_m, asymmetric=False,
                               ring=ring or inner_radius_m is not None, radius_m=radius_m,
                               inner_radius_m=inner_radius_m)
    if k is BoardKind.ACIRCLES:
        return CircleGridBoard(cols, rows, spacing_m, asymmetric=True, radius_m=radius_m)
    if k is BoardKind.CHESSBOARD:
        return ChessboardBoard(cols, rows, spacing_m)
    return CharucoBoard(cols, rows, spacing_m, marker_m if marker_m else 0.7 * spacing_m,
                        dictionary)


# --------------------------------------------------------------------------------- render

def board_coordinates(camera: CameraModel, T_cam_from_board: Extrinsics
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each pixel centre's ray meets the board plane.

    Returns (x, y, valid): (H, W) float64 board coordinates (metres) and a bool mask of the
    pixels whose ray hits the plane in front of the camera.
    """
    rays = camera.pixel_rays()
    R = T_cam_from_board.R
    t = T_cam_from_board.t
    n = R[:, 2]
    denom = rays[..., 0] * n[0] + rays[..., 1] * n[1] + n[2]
    num = float(n @ t)
    with np.errstate(divide='ignore', invalid='ignore'):
        lam = num / denom
    valid = np.isfinite(lam) & (lam > 0)
    lam = np.where(valid, lam, 0.0)
    px = lam * rays[..., 0] - t[0]
    py = lam * rays[..., 1] - t[1]
    pz = lam - t[2]
    x = R[0, 0] * px + R[1, 0] * py + R[2, 0] * pz  # R^T (X - t)
    y = R[0, 1] * px + R[1, 1] * py + R[2, 1] * pz
    return x, y, valid


def render_board(board: Board, camera: CameraModel, T_cam_from_board: Extrinsics, *,
                 ink: float = 0.08, paper: float = 0.9, background: float = 0.35,
                 supersample: int = 3) -> np.ndarray:
    """Ray-cast the board as seen by ``camera``; (H, W) float32 in [0, 1].

    Each pixel is the mean of ``supersample``^2 sub-pixel boxes; each box's ink coverage is
    evaluated analytically (signed distance to the nearest edge over the box's extent along
    the edge normal, through the local Jacobian of the pixel -> board map), so edges and
    corners are anti-aliased without sampling noise; the sub-pixel boxes are placed in the
    board plane with the same Jacobian (exact to second order). ``ink`` / ``paper`` are the
    reflectances of print and paper (swap them for a light-on-dark board), ``background`` is
    what lies outside the board's paper. Distortion comes from the camera's pixel rays.
    """
    if supersample < 1:
        raise CalibrationError(f'expected supersample >= 1, got {supersample}')
    x, y, valid = board_coordinates(camera, T_cam_from_board)
    out = np.full(x.shape, np.float32(background), np.float32)
    x0, y0, x1, y1 = (np.float32(v) for v in board.extent())
    dxu = np.gradient(x, axis=1).astype(np.float32)
    dxv = np.gradient(x, axis=0).astype(np.float32)
    dyu = np.gradient(y, axis=1).astype(np.float32)
    dyv = np.gradient(y, axis=0).astype(np.float32)
    on_board = valid & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
    rows = np.nonzero(on_board.any(axis=1))[0]
    cols = np.nonzero(on_board.any(axis=0))[0]
    if rows.size == 0:
        return out
    h, w = x.shape
    crop = (slice(max(rows[0] - 2, 0), min(rows[-1] + 3, h)),
            slice(max(cols[0] - 2, 0), min(cols[-1] + 3, w)))
    fp = Footprint(dxu[crop], dxv[crop], dyu[crop], dyv[crop], 1.0 / supersample)
    xf = x[crop].astype(np.float32)
    yf = y[crop].astype(np.float32)
    offs = ((np.arange(supersample, dtype=np.float32) + 0.5) / supersample - 0.5)
    acc_ink = np.zeros(xf.shape, np.float32)
    acc_on = np.zeros(xf.shape, np.float32)
    for dv in offs:
        for du in offs:
            sx = xf + du * fp.dxu + dv * fp.dxv
            sy = yf + du * fp.dyu + dv * fp.dyv
            on = _band(sx, x0, x1, fp.wx)
            on *= _band(sy, y0, y1, fp.wy)
            acc_on += on
            on *= board.ink(sx, sy, fp)
            acc_ink += on
    k = np.float32(1.0 / supersample ** 2)
    img = (np.float32(background) + (k * acc_on) * np.float32(paper - background)
           + (k * acc_ink) * np.float32(ink - paper))
    img = np.where(valid[crop] & np.isfinite(img), img, np.float32(background))
    out[crop] = np.clip(img, 0.0, 1.0)
    return out


def project_board(board: Board, camera: CameraModel, T_cam_from_board: Extrinsics
                  ) -> np.ndarray:
    """Ground-truth image points: (N, 2) float64 projections of ``board.object_points()``."""
    return camera.project(T_cam_from_board.apply(board.object_points().astype(np.float64)))


# ------------------------------------------------------------------- image degradations

def blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur (lens defocus), sigma in pixels; float32."""
    if sigma_px <= 0:
        return np.asarray(image, np.float32)
    return cv2.GaussianBlur(np.asarray(image, np.float32), (0, 0), sigma_px)


def add_noise(image: np.ndarray, sigma: float, seed: int | np.random.Generator = 0
              ) -> np.ndarray:
    """Additive Gaussian noise of standard deviation ``sigma`` (image units), clipped [0, 1]."""
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    img = np.asarray(image, np.float32)
    return np.clip(img + rng.normal(0.0, sigma, img.shape).astype(np.float32), 0.0, 1.0)


def uneven_lighting(image: np.ndarray, strength: float = 0.6,
                    centre: tuple[float, float] = (0.35, 0.4), sigma: float = 0.45,
                    gradient: tuple[float, float] = (0.15, -0.1)) -> np.ndarray:
    """Multiply by a flood-illuminator gain: a Gaussian hot spot at ``centre`` (fractions of
    the width / height) of width ``sigma`` (fraction of the diagonal) over a floor of
    ``1 - strength``, tilted by a linear ``gradient`` across the image. Max gain 1."""
    img = np.asarray(image, np.float32)
    h, w = img.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    diag = math.hypot(w, h)
    r2 = ((u - centre[0] * w) ** 2 + (v - centre[1] * h) ** 2) / (sigma * diag) ** 2
    gain = (1.0 - strength) + strength * np.exp(-0.5 * r2)
    gain *= 1.0 + gradient[0] * (u / w - 0.5) + gradient[1] * (v / h - 0.5)
    gain /= gain.max()
    if img.ndim == 3:
        gain = gain[..., None]
    return (img * gain).astype(np.float32)


def to_uint8(image: np.ndarray) -> np.ndarray:
    """[0, 1] float to uint8 (rounded)."""
    return np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)


def to_uint16(image: np.ndarray, peak: int = 65535) -> np.ndarray:
    """[0, 1] float to uint16 with 1.0 at ``peak`` (e.g. 1023 for a dim 10-bit IR frame)."""
    return np.round(np.clip(image, 0.0, 1.0) * float(peak)).astype(np.uint16)


def to_rgb(image: np.ndarray, tint: tuple[float, float, float] = (1.0, 0.97, 0.9)) -> np.ndarray:
    """A grey [0, 1] render as an (H, W, 3) uint8 RGB image under slightly warm light."""
    img = np.asarray(image, np.float32)[..., None] * np.asarray(tint, np.float32)
    return to_uint8(img)


# ------------------------------------------------------------------------------- poses

def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    return cv2.Rodrigues((np.asarray(axis, np.float64) * angle).reshape(3, 1))[0]


@dataclass(frozen=True)
class _View:
    camera: CameraModel
    T_from_ref: Extrinsics | None = field(default=None)


def _visible(board: Board, T: Extrinsics, views: Sequence[_View], margin_px: float,
             quiet_zone: float, overhang: float = 0.0) -> bool:
    x0, y0, x1, y1 = board.pattern_extent()
    ex0, ey0, ex1, ey1 = board.extent()
    # the pattern plus quiet_zone x the board's margin must be in the image; with an
    # overhang, that region shrinks by that fraction of the pattern's size on each side
    q = quiet_zone
    ox, oy = overhang * (x1 - x0), overhang * (y1 - y0)
    gx = np.linspace(x0 + q * (ex0 - x0) + ox, x1 + q * (ex1 - x1) - ox, 9)
    gy = np.linspace(y0 + q * (ey0 - y0) + oy, y1 + q * (ey1 - y1) - oy, 9)
    border = np.array([(x, y, 0.0) for x in gx for y in (gy[0], gy[-1])]
                      + [(x, y, 0.0) for y in gy for x in (gx[0], gx[-1])])
    for view in views:
        Tc = T if view.T_from_ref is None else _compose(view.T_from_ref, T)
        p = Tc.apply(border)
        if np.any(p[:, 2] <= 0.05):
            return False
        uv = view.camera.project(p)
        if not np.all(np.isfinite(uv)):
            return False
        if (uv[:, 0].min() < margin_px or uv[:, 1].min() < margin_px
                or uv[:, 0].max() > view.camera.width - 1 - margin_px
                or uv[:, 1].max() > view.camera.height - 1 - margin_px):
            return False
    return True


def _compose(a: Extrinsics, b: Extrinsics) -> Extrinsics:
    """a ∘ b without the frame-name check (frames of generated poses are nominal)."""
    r = a.R @ b.R
    t = a.R @ b.t + a.t
    return Extrinsics(tuple(r.ravel().tolist()), tuple(t.tolist()), a.parent, b.child)


def board_pose_sequence(n: int, distance_m: float = 0.5, seed: int = 0, *,
                        board: Board | None = None, camera: CameraModel | None = None,
                        others: Sequence[tuple[CameraModel, Extrinsics]] = (),
                        max_tilt_deg: float = 35.0, min_tilt_deg: float = 15.0,
                        max_roll_deg: float = 15.0, distance_jitter: float = 0.15,
                        margin_px: float = 6.0, quiet_zone: float = 0.25,
                        overhang: float = 0.0,
                        regions: Sequence[tuple[int, int]] | None = None,
                        frame: str | None = None) -> list[Extrinsics]:
    """``n`` varied, non-degenerate board poses ``T_cam_from_board`` (metres).

    Tilts of ``min_tilt_deg`` .. ``max_tilt_deg`` about axes that turn round the optical axis
    (golden-angle steps, so any 3 consecutive poses span different directions), a roll of up
    to ``max_roll_deg``, distances ``distance_m`` x (1 +- ``distance_jitter``), and the board
    centre aimed at a shuffled 3x3 grid of image regions (``regions``: a subset of them as
    (column, row) in {-1, 0, 1}, e.g. the corners only).

    With ``board`` and ``camera`` the board is pushed as far towards that region's image
    edge as it can go while the whole pattern (and ``quiet_zone`` x its margin) stays
    ``margin_px`` inside the image of ``camera`` and of every ``(camera,
    T_other_from_camera)`` in ``others`` (e.g. the RGB camera of a rig, ``T_rgb_from_ir``),
    so the views cover the image. ``overhang``: the fraction of the pattern's width / height
    that may hang out of the image on each side (partial views, for ChArUco boards; 0: the
    whole pattern is seen). Without a camera the board centre is aimed within about
    +-0.25 x the distance.

    The poses' parent frame is ``frame`` (default ``camera_<camera.name>_optical_frame``, or
    'camera'), the child 'board'. Deterministic for a seed.
    """
    if n < 1:
        raise CalibrationError(f'expected n >= 1 poses, got {n}')
    rng = np.random.default_rng(seed)
    golden = math.pi * (3.0 - math.sqrt(5.0))
    phase = rng.uniform(0, 2 * math.pi)
    cells = [(cx, cy) for cy in (-1, 0, 1) for cx in (-1, 0, 1)]
    if regions is not None:
        cells = [(int(cx), int(cy)) for cx, cy in regions]
        if not cells or any(abs(c) > 1 for cell in cells for c in cell):
            raise CalibrationError(f'expected regions in {{-1, 0, 1}}^2, got {regions}')
    order: list[tuple[int, int]] = []
    while len(order) < n:
        order.extend(cells[i] for i in rng.permutation(len(cells)))
    views = []
    if camera is not None:
        views = [_View(camera)] + [_View(c, T) for c, T in others]
    if board is not None:
        bx0, by0, bx1, by1 = board.pattern_extent()
        centre = np.array([0.5 * (bx0 + bx1), 0.5 * (by0 + by1), 0.0])
    else:
        centre = np.zeros(3)
    poses: list[Extrinsics] = []
    parent = frame or (f'camera_{camera.name}_optical_frame' if camera is not None
                       else 'camera')
    for k in range(n):
        az = phase + k * golden
        tilt = math.radians(rng.uniform(min_tilt_deg, max_tilt_deg))
        roll = math.radians(rng.uniform(-max_roll_deg, max_roll_deg))
        R = _rot(np.array([math.cos(az), math.sin(az), 0.0]), tilt) @ _rot(
            np.array([0.0, 0.0, 1.0]), roll)
        d = distance_m * (1.0 + rng.uniform(-distance_jitter, distance_jitter))
        cx, cy = order[k]
        fx = cx * rng.uniform(0.7, 1.0) + (rng.uniform(-0.3, 0.3) if cx == 0 else 0.0)
        fy = cy * rng.uniform(0.7, 1.0) + (rng.uniform(-0.3, 0.3) if cy == 0 else 0.0)
        if views and board is not None:
            cam = views[0].camera
            half = np.array([(cam.width / 2) / cam.intrinsics.fx,
                             (cam.height / 2) / cam.intrinsics.fy])
            T = None
            for _ in range(60):
                for scale in np.linspace(1.0, 0.0, 41):
                    aim = np.array([fx * half[0] * scale, fy * half[1] * scale, 1.0]) * d
                    cand = Extrinsics.create(R, aim - R @ centre, parent, 'board')
                    if _visible(board, cand, views, margin_px, quiet_zone, overhang):
                        T = cand
                        break
                if T is not None:
                    break
                d *= 1.05  # the board does not fit: step back
            if T is None:
                raise CalibrationError(
                    f'expected the board to fit in the image at {distance_m} m, got no pose'
                )
        else:
            aim = np.array([0.25 * fx, 0.18 * fy, 1.0]) * d
            T = Extrinsics.create(R, aim - R @ centre, parent, 'board')
        poses.append(T)
    return poses


def views_tilt_deg(poses: Sequence[Extrinsics]) -> np.ndarray:
    """(n,) angle between each board's normal and the optical axis, degrees."""
    return np.array([math.degrees(math.acos(min(1.0, abs(p.R[2, 2])))) for p in poses])
