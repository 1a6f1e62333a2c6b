"""Holes in the aligned depth: the footprints that fill upsampling holes (RGB pixels between
the direct hits where the RGB camera samples more finely than the depth camera) and the
optional fill of small holes with the nearest valid pixel."""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereofas_ros.align.projection import Rays, Shift
from stereofas_ros.camera import CameraModel

_MAX_FOOTPRINT_HALF = 8.0  # px: footprints are clipped to this half size
_FOOTPRINT_MARGIN = 0.1  # px: footprint rectangles are grown by this (see Footprints.fill)
_FOOTPRINT_NEAR_MM = 100.0  # footprints are exact (to O((t / z)^2)) from here to infinity


class Footprints:
    """The projected footprints of depth pixels in the RGB image, for one calibration.

    A depth pixel's footprint: its corners (u -/+ 0.5, v -/+ 0.5) projected at the pixel's
    own depth; the RGB pixel centres inside the rectangle they span, grown by
    _FOOTPRINT_MARGIN, take its value where no depth pixel hits them directly. Built once
    per :class:`DepthToColor` from its rays (rays: the pixel centres', corner_rays: the
    (H + 1) x (W + 1) corners', in the RGB frame; shift: its translation).

    idx: (F,) int64, the depth pixels whose footprint can cover an RGB pixel other than
    their direct hit (often none: then the pass costs nothing); table: (8, F) float32, their
    corner offsets (see :meth:`_footprint_pixels`); reach (px): how far a footprint can
    reach; pad, wp, hp: the padding and size of the aligner's canvas, so that footprints
    never leave it; u, v: (N,) float32 projected centres (padded canvas coordinates + 0.5),
    written by the aligner's direct pass (empty when F = 0). The loops are compiled
    (:mod:`.kernels`, imported here: numba only in a process that aligns).
    """

    def __init__(self, ir_model: CameraModel, rgb_model: CameraModel, rays: Rays,
                 corner_rays: Rays, shift: Shift) -> None:
        self._w = ir_model.width
        self._n = ir_model.width * ir_model.height
        self._rgb_shape = rgb_model.height, rgb_model.width
        from stereofas_ros.align import kernels

        self._kernels = kernels
        self._rays, self._corner_rays, self._shift = rays, corner_rays, shift
        self._lens = kernels.lens_constants(rgb_model, 0.0, 0.0)
        # Which depth pixels' footprints can reach an RGB pixel centre other than their direct
        # hit (extent >= 0.5 px from the projected centre), and how far (reach, px).
        self.idx, self.table, half = self._footprint_pixels()
        # Bounds of a footprint's corner offsets at depth d (mm): far + slope / d (see fill).
        self._far_max = float(np.nanmax(np.abs(self.table[:4]), initial=0.0))
        self._slope_max = float(np.nanmax(np.abs(self.table[4:]), initial=0.0))
        self.reach = int(math.ceil(min(half, _MAX_FOOTPRINT_HALF) + _FOOTPRINT_MARGIN + 0.5))
        self.pad = 2 * self.reach + 3  # footprint spans (<= 2 reach + 1) never leave the canvas
        self.wp, self.hp = rgb_model.width + 2 * self.pad, rgb_model.height + 2 * self.pad
        self._holes = np.zeros((self.hp, self.wp), np.uint8)
        m = self._n if self.idx.size else 0
        self.u, self.v = np.empty(m, np.float32), np.empty(m, np.float32)

    @property
    def fraction(self) -> float:
        """Fraction of depth pixels whose footprint can fill a pixel beyond their direct hit."""
        return self.idx.size / self._n

    def _corners(self, d: np.ndarray, idx: np.ndarray) -> tuple[
            np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """Projected centre (u, v) and top-left / bottom-right corners ((u, v), (u, v)) of
        depth pixels ``idx`` (flat) at depths d (mm, float32), inner RGB pixel coordinates."""
        k = idx.size
        f32 = np.float32
        z = np.empty(k, f32)
        w = self._w
        tl = idx + idx // w  # top-left corner index in the (H + 1) x (W + 1) corner grid
        sh = self._shift
        out = []
        for rays in (self._rays.take(idx), self._corner_rays.take(tl),
                     self._corner_rays.take(tl + (w + 2))):
            u, v = np.empty(k, f32), np.empty(k, f32)
            self._kernels.project(d, rays.a, rays.b, rays.c, sh.tx, sh.ty, sh.tz, self._lens,
                                  False, f32(0.0), f32(0.0), u, v, z)
            out.append((u, v))
        (u, v), tl_uv, br_uv = out
        return u, v, tl_uv, br_uv

    def _footprint_pixels(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Depth pixels whose footprint reaches >= 0.5 px from their projected centre at some
        depth >= 100 mm (so it can cover an RGB pixel other than its direct hit), their
        footprint table and the largest extent (px).

        The table (8, F) float32 holds, per such pixel, the offsets (du_tl, dv_tl, du_br, dv_br)
        of the projected top-left and bottom-right corners from the projected centre at
        w = 1 / z = 0, then their slopes in w (per 1/mm): offsets are linear in w to
        O((|t| / z)^2), evaluated exactly at z = infinity and z = 100 mm.
        """
        idx = np.arange(self._n, dtype=np.int64)
        offs = []
        for z in (1e12, _FOOTPRINT_NEAR_MM):
            d = np.full(self._n, z, np.float32)
            u, v, tl, br = self._corners(d, idx)
            offs.append(np.stack([tl[0] - u, tl[1] - v, br[0] - u, br[1] - v]))
        ext = np.nan_to_num(np.max(np.abs(np.concatenate(offs)), axis=0), nan=0.0)
        flagged = np.flatnonzero(ext >= 0.5 - 1e-3)
        far, near = (o[:, flagged] for o in offs)
        table = np.concatenate([far, (near - far) * np.float32(_FOOTPRINT_NEAR_MM)])
        # NaN (a corner ray behind the RGB camera) degrades to the other corner: <= 1 px
        table = np.ascontiguousarray(table, dtype=np.float32)
        return flagged, table, float(ext.max(initial=0.0))

    def fill(self, d: np.ndarray, canvas: np.ndarray, hole: np.ndarray, pidx: np.ndarray,
             key: np.ndarray) -> None:
        """Z-buffer the footprints of depth pixels into the RGB pixels that no depth pixel hits
        directly (``hole``, (Hc, Wc) bool), in place on the padded canvas.

        d: (N,) uint16 depth (mm); canvas: the direct pass's flat int64 z-buffer (+ a dummy
        cell); pidx, key: its (N,) canvas cell and key per depth pixel (and :attr:`u`,
        :attr:`v` its projected centres).

        Only depth pixels that can reach beyond their direct hit, and whose direct hit lies
        within reach of a hole, are splatted. Rectangles are grown by _FOOTPRINT_MARGIN px:
        each footprint is projected at its own pixel's depth, so neighbours on a slanted
        surface leave sub-pixel parallax gaps (~f |t| dz / z^2) that would read as holes.
        """
        if not hole.any():
            return
        hc, wc = self._rgb_shape
        p = self.pad
        holes = self._holes
        holes[p:p + hc, p:p + wc] = hole  # the padding stays 0: never a target
        r_near = self._reach_at(d)
        near = cv2.dilate(holes, np.ones((2 * r_near + 1, 2 * r_near + 1), np.uint8)).ravel()
        # invalid depth sits on the canvas' outer ring, never near a hole
        f32 = np.float32
        self._kernels.splat_footprints(
            self.idx, self.table, d, self.u, self.v, key, pidx, near, holes.ravel(), canvas,
            self.reach, self.wp, self.hp, f32(0.5 + _FOOTPRINT_MARGIN),
            f32(_FOOTPRINT_MARGIN - 0.5))

    def _reach_at(self, d: np.ndarray) -> int:
        """How many cells from its own direct hit a footprint of this frame can cover.

        A footprint covers the cell centres within its corners' offsets (at most
        far_max + slope_max / d px from the projected centre, d the frame's nearest depth)
        grown by the margin, and the projected centre lies within 0.5 px of its direct hit's
        centre. At face distances this is 1 where the global reach (any depth >= 100 mm, and
        the clipping) is 2: a 3x3 instead of a 5x5 neighbourhood of each hole to search."""
        nearest = int(np.min(d, where=d > 0, initial=np.iinfo(np.uint16).max))
        half = self._far_max + self._slope_max / max(nearest, 1)
        return min(self.reach, math.floor(half + _FOOTPRINT_MARGIN + 0.5 + 1e-3))


def fill_small_holes(depth: np.ndarray, src: np.ndarray, max_area: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Fill connected invalid regions of at most ``max_area`` pixels (4-connected) with the
    nearest valid pixel's depth and source index."""
    invalid = (depth == 0).astype(np.uint8)
    if not invalid.any() or invalid.all():
        return depth, src
    n, labels, stats, _ = cv2.connectedComponentsWithStats(invalid, connectivity=4)
    small = stats[:, cv2.CC_STAT_AREA] <= max_area
    small[0] = False  # label 0: the valid pixels
    todo = small[labels]
    if not todo.any():
        return depth, src
    _, nearest = cv2.distanceTransformWithLabels(invalid, cv2.DIST_L2, 5,
                                                 labelType=cv2.DIST_LABEL_PIXEL)
    valid_lin = np.flatnonzero(invalid.ravel() == 0)  # label k -> k-th valid pixel (raster)
    pick = valid_lin[nearest[todo] - 1]
    depth = depth.copy()
    src = src.copy()
    depth[todo] = depth.ravel()[pick]
    src[todo] = src.ravel()[pick]
    return depth, src
