"""A grid finder for blob centres that copes with strong perspective: the lattice is grown
from a seed by local prediction and then matched to the board's lattice as a whole.

OpenCV's circle-grid finders (``findCirclesGrid`` on points) assume a nearly square view of
the cells: the default one picks the lattice basis from the nearest-neighbour vectors, and
on a strongly foreshortened view (a 40 deg tilt about the board's vertical axis, on a camera
whose pixels are 5 % taller than wide) the short diagonal of a cell is shorter than its
side, so it picks the diagonal and returns a broken grid; the clustering one takes the
longer side of the pattern's outline for the side with more circles, which a foreshortened
9 x 6 board turns round. Here the basis may be any basis of the lattice (the diagonal
too): the grid is grown from a seed, each neighbour predicted from the step to its own
neighbour (perspective changes the step by a few per cent per cell), and the integer
coordinates of the grown set are matched to the board's lattice under every unimodular
change of basis (shear, rotation, mirror), so the labelling follows the board's outline.
"""

from __future__ import annotations

import itertools

import numpy as np

_STEPS = ((1, 0), (-1, 0), (0, 1), (0, -1))


def _unimodular() -> np.ndarray:
    """(K, 2, 2) int64 integer matrices with entries in -2..2 and determinant +-1."""
    mats = [np.array(m, np.int64).reshape(2, 2) for m in itertools.product(range(-2, 3),
                                                                           repeat=4)]
    return np.array([m for m in mats if abs(round(float(np.linalg.det(m)))) == 1])


_UNIMODULAR = _unimodular()


def grid_lattice(obj_xy: np.ndarray, spacing: float, asymmetric: bool) -> np.ndarray:
    """(N, 2) int64 coordinates of the board points on their square lattice: (x, y) / s for
    a symmetric grid; ((x + y) / 2 s, (x - y) / 2 s) for an asymmetric one (its nearest
    neighbours are at (+-s, +-s), a square lattice turned by 45 deg)."""
    q = np.asarray(obj_xy, np.float64) / spacing
    if asymmetric:
        q = np.stack([0.5 * (q[:, 0] + q[:, 1]), 0.5 * (q[:, 0] - q[:, 1])], axis=1)
    return np.rint(q).astype(np.int64)


def _grow(pts: np.ndarray, dist: np.ndarray, seed: int, tol: float
          ) -> dict[tuple[int, int], int] | None:
    """Integer lattice coordinates -> candidate index, grown from ``seed``."""
    order = np.argsort(dist[seed])
    u = pts[order[1]] - pts[seed]
    v = None
    for j in order[2:8]:
        w = pts[j] - pts[seed]
        cross = abs(u[0] * w[1] - u[1] * w[0])
        if cross > 0.5 * np.linalg.norm(u) * np.linalg.norm(w):
            v = w
            break
    if v is None:
        return None
    coords: dict[tuple[int, int], int] = {(0, 0): seed}
    taken = {seed: (0, 0)}
    basis = {(0, 0): np.stack([u, v], axis=1)}
    queue = [(0, 0)]
    while queue:
        lc = queue.pop(0)
        i = coords[lc]
        for e in _STEPS:
            nxt = (lc[0] + e[0], lc[1] + e[1])
            if nxt in coords:
                continue
            back = (lc[0] - e[0], lc[1] - e[1])
            if back in coords:
                step = pts[i] - pts[coords[back]]
            else:
                step = basis[lc] @ np.array(e, np.float64)
            pred = pts[i] + step
            d = np.linalg.norm(pts - pred, axis=1)
            j = int(np.argmin(d))
            if d[j] > tol * np.linalg.norm(step) or j in taken:
                continue
            coords[nxt] = j
            taken[j] = nxt
            b = basis[lc].copy()
            axis = 0 if e[0] else 1
            b[:, axis] = (pts[j] - pts[i]) * (e[0] + e[1])
            basis[nxt] = b
            queue.append(nxt)
    return coords


def lattice_grids(centres: np.ndarray, lattice: np.ndarray, tol: float = 0.3,
                  seeds: int = 3) -> list[np.ndarray]:
    """Grids of blob ``centres`` (M, 2) matching the board's ``lattice`` (N, 2) (see
    :func:`grid_lattice`), grown from the ``seeds`` centres nearest the centres' median.

    tol: a neighbour must lie within ``tol`` x the step of its prediction. Returns a list
    of (N, 2) float32 arrays, row k the centre labelled board point k (in some labelling
    among the board's symmetries: see ``canonical_order``); empty if none matches.
    """
    pts = np.asarray(centres, np.float64).reshape(-1, 2)
    board = np.asarray(lattice, np.int64)
    n = len(board)
    if len(pts) < max(n, 3):
        return []
    dist = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
    med = np.median(pts, axis=0)
    found: list[np.ndarray] = []
    seen: set[tuple[int, ...]] = set()
    board_min = board.min(axis=0)
    big = 1 << 20
    board_keys = np.sort((board[:, 0] - board_min[0]) * big + (board[:, 1] - board_min[1]))
    for seed in np.argsort(np.linalg.norm(pts - med, axis=1))[:seeds]:
        coords = _grow(pts, dist, int(seed), tol)
        if coords is None or len(coords) < n:
            continue
        lc = np.array(list(coords.keys()), np.int64)
        idx = np.array(list(coords.values()), np.int64)
        key_of_board = (board[:, 0] - board_min[0]) * big + (board[:, 1] - board_min[1])
        rank = np.searchsorted(board_keys, key_of_board)
        extent = board.max(axis=0) - board_min
        for A in _UNIMODULAR:
            q = lc @ A.T
            if np.any(q.max(axis=0) - q.min(axis=0) < extent):
                continue
            # the translations that put the board's first point on a grown point
            shifts = q - board[0]
            keys = ((q[None, :, 0] - shifts[:, None, 0] - board_min[0]) * big
                    + (q[None, :, 1] - shifts[:, None, 1] - board_min[1]))
            hits = np.isin(keys, board_keys)
            for k in np.nonzero(np.count_nonzero(hits, axis=1) == n)[0]:
                hit = hits[k]
                pos = np.searchsorted(board_keys, keys[k][hit])
                sel = idx[hit][np.argsort(pos)][rank]
                tag = tuple(sorted(sel.tolist()))
                if tag in seen:
                    continue
                seen.add(tag)
                found.append(pts[sel].astype(np.float32))
        if found:
            break
    return found
