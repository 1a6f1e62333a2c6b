"""Holes in the aligned depth: the footprints that fill upsampling holes (RGB pixels between
the direct hits where the RGB camera samples more finely than the depth camera) and the
optional fill of small holes with the nearest valid pixel."""

from __future__ import annotations

import math

import cv2
import numpy as np

from stereofas_ros.align.projection import BLOCK, Rays, RgbProjector, Shift, normalised_coords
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
    written by the aligner's direct pass (empty when F = 0).
    """

    def __init__(self, ir_model: CameraModel, rgb_model: CameraModel, rays: Rays,
                 corner_rays: Rays, shift: Shift) -> None:
        self._w = ir_model.width
        self._n = ir_model.width * ir_model.height
        self._rgb_shape = rgb_model.height, rgb_model.width
        self._rays, self._corner_rays, self._shift = rays, corner_rays, shift
        self._proj = RgbProjector(rgb_model, 0.0, 0.0)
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
        tmp = [np.empty(k, f32) for _ in range(7)]
        w = self._w
        tl = idx + idx // w  # top-left corner index in the (H + 1) x (W + 1) corner grid
        out = []
        for rays in (self._rays.take(idx), self._corner_rays.take(tl),
                     self._corner_rays.take(tl + (w + 2))):
            x, y, ww, den = tmp[:4]
            normalised_coords(d, rays, self._shift, x, y, ww, den)
            u, v = np.empty(k, f32), np.empty(k, f32)
            self._proj(x, y, u, v, *tmp[4:7])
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
        fp = self.idx
        pos = np.flatnonzero(near[pidx[fp]])
        if pos.size == 0:
            return
        targets = np.append(holes.ravel(), np.uint8(0)).view(bool)  # + the dummy cell
        if fp.size == self._n and pos.size > 0.5 * fp.size:
            # every pixel can splat and most are near a hole (the RGB camera samples more
            # finely everywhere): contiguous slices instead of gathers
            blocks: list[np.ndarray | slice] = [
                slice(st, min(st + BLOCK, fp.size)) for st in range(0, fp.size, BLOCK)]
        else:
            blocks = [pos[st:st + BLOCK] for st in range(0, pos.size, BLOCK)]
        for b in blocks:
            self._splat(b, d, targets, canvas, key)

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

    def _splat(self, pos: np.ndarray | slice, d: np.ndarray, targets: np.ndarray,
               canvas: np.ndarray, keys: np.ndarray) -> None:
        """Z-buffer the footprints of the depth pixels ``idx[pos]`` into the flat
        padded canvas at the cells where ``targets`` is set (its last cell is a dummy).
        Invalid depth pixels in a slice are harmless: their centres sit on the outer ring."""
        r, wp, hp = self.reach, self.wp, self.hp
        dummy = targets.size - 1
        f32 = np.float32
        if isinstance(pos, slice):  # idx is the identity
            cand = pos
            tab = self.table[:, pos]
            off = tab[:4].copy()
            uc, vc, key = self.u[pos], self.v[pos], keys[pos]
        else:
            cand = self.idx[pos]
            tab = self.table
            off = np.stack([np.take(tab[i], pos) for i in range(4)])
            tab = np.stack([np.take(tab[i], pos) for i in range(4, 8)])
            uc, vc, key = (np.take(a, cand) for a in (self.u, self.v, keys))
        w = np.divide(f32(1.0), d[cand], dtype=f32)
        off += tab[-4:] * w  # corner offsets at this depth
        span = f32(2 * r + 1)
        spans = []
        # centres are in padded coordinates + 0.5: first = ceil(u - 0.5 + lo - margin)
        for c, a, b, top in ((uc, off[0], off[2], wp), (vc, off[1], off[3], hp)):
            first = np.fmin(a, b)
            first += c
            first -= f32(0.5 + _FOOTPRINT_MARGIN)
            np.ceil(first, out=first)
            end = np.fmax(a, b)
            end += c
            end += f32(_FOOTPRINT_MARGIN - 0.5)
            np.ceil(end, out=end)
            end -= first
            np.clip(first, f32(0.0), f32(top - 2 * r - 2), out=first)  # NaN stays NaN
            np.clip(end, f32(0.0), span, out=end)
            spans.append((first, end))
        (x0, nx), (y0, ny) = spans
        lin0 = y0 * f32(wp) + x0  # exact in float32 below 2^24 cells
        cnt_x = int(np.nanmax(nx, initial=0.0))
        cnt_y = int(np.nanmax(ny, initial=0.0))
        ok = np.empty(nx.shape, bool)
        for oy in range(cnt_y):
            in_y = ny > oy
            for ox in range(cnt_x):
                np.greater(nx, ox, out=ok)  # False for NaN
                ok &= in_y
                t = np.where(ok, lin0 + f32(oy * wp + ox), f32(dummy)).astype(np.int64)
                t = np.where(targets[t], t, dummy)
                np.minimum.at(canvas, t, key)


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
