"""Grid point labelling shared by the grid detectors: the square lattice's symmetries, the
canonical (upright, unmirrored) order, the homography Jacobian and residual and the point
spacing."""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np


def grid_symmetries(obj_xy: np.ndarray) -> list[np.ndarray]:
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


def jacobian_at(H: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(2, 2) float64 Jacobian d(u, v) / d(x, y) of the homography ``H`` (3, 3), board xy
    (metres) -> pixels, at the board point ``xy`` (2,): pixels per metre along each axis.

    Its determinant's sign tells a mirrored view; its singular values give the local scale
    and foreshortening (the detectors' labelling and refinement windows, the tilt of a view).
    """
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
    tol = 0.3 * neighbour_spacing_px(points)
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
            J = jacobian_at(H, centre)
            if np.linalg.det(J) <= 0:
                continue
            score = J[0, 0] / (np.hypot(J[0, 0], J[1, 0]) + 1e-12)
            if score > best_score + 1e-9:
                best, best_score = cand.astype(np.float32), score
    return best


def homography_residual(obj_xy: np.ndarray, points: np.ndarray) -> float:
    """RMS distance (pixels) of the (N, 2) ``points`` from the board points ``obj_xy`` (N, 2)
    mapped by the least-squares homography between them; inf if there is none. The
    detectors keep, of several detections of one board, the one with the smallest."""
    obj = np.asarray(obj_xy, np.float64).reshape(-1, 2)
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    if len(obj) < 4:
        return math.inf
    H, _ = cv2.findHomography(obj, pts, 0)
    if H is None or not np.all(np.isfinite(H)):
        return math.inf
    fit = cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum((fit - pts) ** 2, axis=1))))


def transpose_labels(cols: int, rows: int) -> np.ndarray:
    """(cols * rows,) index permutation p with ``found[p]`` labelled as the board when
    ``found`` is a grid detected with the pattern size turned round, (rows, cols): the
    detector's row a, point b is the board's row b, column a (a mirrored labelling, which
    :func:`canonical_order` turns into a proper one)."""
    i, j = np.meshgrid(np.arange(rows), np.arange(cols), indexing='ij')
    return (j * rows + i).ravel()


def row_pair_swap(cols: int, rows: int) -> np.ndarray:
    """(cols * rows,) index permutation: the labels with rows 0 <-> 1, 2 <-> 3, ... exchanged
    (OpenCV's asymmetric-grid finder sometimes starts on the wrong row of a pair; an
    ``alternatives`` entry of :func:`canonical_order`)."""
    order: list[int] = []
    for i in range(rows):
        src = i + 1 if i % 2 == 0 else i - 1
        src = i if src >= rows else src
        order.extend(range(src * cols, src * cols + cols))
    return np.array(order)


def neighbour_spacing_px(points: np.ndarray) -> float:
    """Median distance from each of the (N, 2) ``points`` to its nearest neighbour, in their
    units (pixels); 0 for fewer than two points."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    d = np.linalg.norm(p[:, None, :] - p[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))
