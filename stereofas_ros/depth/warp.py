"""Sampling an image at ``u - d(u, v)``: the warps of the reference (or right image) that the
coarse propagation and the Lucas-Kanade refinement compare the scene with."""

from __future__ import annotations

import cv2
import numpy as np

from stereofas_ros.depth.scratch import Scratch

OVERSAMPLE = 2
"""Reference up-sampling factor along rows (cubic), for the sub-pixel warp."""


class Warper:
    """A normalised image up-sampled OVERSAMPLE x along rows (cubic), so that sampling it
    at fractional columns ``u - d(u, v)`` with linear interpolation is nearly cubic-exact
    (the speckle is band-limited by the prefilter's blur)."""

    def __init__(self, img: np.ndarray) -> None:
        h, w = img.shape
        self.up = cv2.resize(img, (w * OVERSAMPLE, h), interpolation=cv2.INTER_CUBIC)
        self.cols = np.ascontiguousarray(np.broadcast_to(
            (np.arange(w, dtype=np.float32) * OVERSAMPLE + (OVERSAMPLE - 1) / 2.0)[None, :],
            (h, w)))
        self.rows = np.ascontiguousarray(np.broadcast_to(
            np.arange(h, dtype=np.float32)[:, None], (h, w)))
        self.cols_h = np.ascontiguousarray(self.cols[: (h + 1) // 2, 0::2])  # pyrDown's grid


class SubWarper:
    """Rows ``rows.start .. rows.start + shape[0]`` of a :class:`Warper`, sampled at
    ``u - d`` for a (shape) disparity map (so bands can be matched independently)."""

    def __init__(self, base: Warper, rows: slice, shape: tuple[int, int]) -> None:
        self._up = base.up[rows.start:rows.start + shape[0]]
        self._cols = base.cols[: shape[0]]
        self._cols_h = base.cols_h[: (shape[0] + 1) // 2]
        self._r = base.rows[: shape[0]]

    def warp(self, d: np.ndarray, ws: Scratch, name: str) -> np.ndarray:
        """The warp into scratch array ``name`` (and ``name + '_map'``)."""
        mx = cv2.scaleAdd(d, -float(OVERSAMPLE), self._cols, dst=ws(name + '_map', d.shape))
        return self._remap(mx, ws(name, d.shape))

    def warp_half(self, dh: np.ndarray, ws: Scratch, name: str, map_name: str = ''
                  ) -> np.ndarray:
        """The warp for the pyrUp of a half-resolution disparity field ``dh``: pyrUp is
        linear and keeps linear ramps, so the sampling map is the pyrUp of the
        half-resolution map (the borders aside, where pyrUp reflects). The map goes to
        scratch array ``map_name`` (default ``name + '_map'``)."""
        mh = cv2.scaleAdd(dh, -float(OVERSAMPLE), self._cols_h[:dh.shape[0]],
                          dst=ws(name + '_hmap', dh.shape))
        shape = self._cols.shape
        mx = cv2.pyrUp(mh, dstsize=(shape[1], shape[0]),
                       dst=ws(map_name or name + '_map', shape))
        return self._remap(mx, ws(name, shape))

    def _remap(self, mx: np.ndarray, out: np.ndarray) -> np.ndarray:
        return cv2.remap(self._up, mx, self._r, cv2.INTER_LINEAR, dst=out,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
