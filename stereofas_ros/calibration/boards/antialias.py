"""Analytic anti-aliasing for the renderer: the pixel footprint on the board and the
coverage of edges, bands and chessboard squares over it."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np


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


POINT_SAMPLE_WIDTH = np.float32(1e-12)
"""The ramp width of a point sample (no footprint): a hard 0 / 1 edge."""


def ramp_coverage(d: np.ndarray, w: np.ndarray | np.float32) -> np.ndarray:
    """Coverage of a sample at signed distance ``d`` inside an edge of ramp width ``w``."""
    r = d / w
    r += np.float32(0.5)
    return np.clip(r, 0.0, 1.0, out=r)


def band_coverage(v: np.ndarray, lo: np.float32, hi: np.float32, w: np.ndarray | np.float32
          ) -> np.ndarray:
    """Coverage of ``lo <= v <= hi`` (an interval much wider than ``w``)."""
    return ramp_coverage(np.minimum(v - lo, hi - v), w)


def checker_coverage(x: np.ndarray, y: np.ndarray, fp: Footprint | None, s: float,
             kx: tuple[int, int], ky: tuple[int, int],
             rect: tuple[float, float, float, float], black_parity: int) -> np.ndarray:
    """Chessboard squares of side ``s``; square (a, b) = (floor(x/s), floor(y/s)) is black
    when ``(a + b) % 2 == black_parity``, inside ``rect``; the inner lines are x = k s for
    k in ``kx`` (inclusive) and likewise y.

    Near a line x = k s the column coverage is ``(1 + tx) / 2`` with ``tx = clip(2 d / w)``
    (d the signed distance), likewise ty; P(a + b even) = (1 + tx ty (-1)^(k + m)) / 2.
    """
    sf = np.float32(s)
    wx, wy = (POINT_SAMPLE_WIDTH, POINT_SAMPLE_WIDTH) if fp is None else (fp.wx, fp.wy)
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
    black *= band_coverage(x, x0, x1, wx)
    black *= band_coverage(y, y0, y1, wy)
    return black
