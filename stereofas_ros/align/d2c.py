"""Depth-to-colour alignment (D2C): depth and IR registered to the RGB camera.

The paper's equation (11) for every depth pixel: undistort with the IR model, back-project with
its depth, move by ``T_rgb_from_ir``, project with the RGB model *including its distortion*.
Where several depth pixels land on one RGB pixel the nearest wins (z-buffer). The output is the
Z of each point in the RGB frame, uint16 millimetres, 0 = invalid, as ``cv2.registerDepth`` and
depth_image_proc give it.

Upsampling holes. Where the RGB camera samples more finely than the depth camera (a RealSense
D435: colour f = 613 px, depth f = 390 px) one-pixel forward projection leaves a lattice of
holes. With ``D2COptions.fill_upsampling_holes`` (on by default) every depth pixel also covers
its projected footprint (librealsense's align, depth_image_proc's fill_upsampling_holes): its
corners (u -/+ 0.5, v -/+ 0.5) are projected at the pixel's own depth and the RGB pixel centres
inside the rectangle they span, grown by 0.1 px (see ``_fill_footprints``), take its value,
z-buffered among footprints. The footprint fills *only* RGB pixels that no depth pixel hits
directly: directly hit pixels keep the exact z-buffer value, so with the option off or on they
are identical. Which depth pixels can reach beyond their own direct hit at all is known when
the aligner is built (in the default rig none can: its RGB camera samples more coarsely, and the
pass costs nothing). RGB pixels with no measured depth stay 0 unless ``hole_fill_max_area`` > 0
(off by default) asks to fill small holes with the nearest valid pixel.

Every aligned pixel remembers which depth (IR) pixel it came from (``Alignment.source_index``),
so that the IR image, or any image in the IR frame, is registered through exactly the same
mapping with one gather (:func:`register_image`).

Cost. What does not change per frame is precomputed when a :class:`DepthToColor` is built (the
undistorted IR rays turned into the RGB frame, the same for pixel corners, the distortion
polynomial with the focal lengths folded in). A frame then costs ~45 vectorised float32
operations per depth pixel, run over blocks of ~32k pixels so the temporaries stay in cache,
and one ``np.minimum.at`` z-buffer over 64-bit keys ``(z_mm << 32) | source_index``.
Rebuild the aligner (or check :meth:`DepthToColor.matches`) when the calibration changes.
"""

from __future__ import annotations

import math
import sys
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from stereofas_ros.camera import CameraModel, DistortionModel, Extrinsics, distort_normalized
from stereofas_ros.errors import CalibrationError, ConfigError, ImageFormatError

__all__ = [
    'CLOUD_DTYPE',
    'POINT_FIELDS',
    'POINT_STEP',
    'Alignment',
    'D2COptions',
    'DepthToColor',
    'PointFieldSpec',
    'make_rgbi',
    'pack_point_cloud',
    'pack_rgb',
    'point_cloud',
    'register_image',
]

_BLOCK = 32768  # pixels per block: float32 temporaries of 128 kB stay in L1/L2
_NO_HIT_Z = 0x10000  # z field of an empty key: wraps to 0 as uint16
_EMPTY = (_NO_HIT_Z << 32) | 0xFFFFFFFF  # empty z-buffer cell: z -> 0, source -> -1
_MAX_FOOTPRINT_HALF = 8.0  # px: footprints are clipped to this half size
_FOOTPRINT_MARGIN = 0.1  # px: footprint rectangles are grown by this (see _fill_footprints)
_FOOTPRINT_NEAR_MM = 100.0  # footprints are exact (to O((t / z)^2)) from here to infinity
_LITTLE = sys.byteorder == 'little'


@dataclass(frozen=True)
class D2COptions:
    """How :class:`DepthToColor` treats RGB pixels that no depth pixel hits directly.

    fill_upsampling_holes: each depth pixel also covers its projected footprint (only RGB
    pixels that no depth pixel hits directly; on by default).
    hole_fill_max_area: fill connected regions of invalid aligned depth with at most this many
    pixels with the nearest valid pixel (0 = off, the default). Applied after the footprints.
    """

    fill_upsampling_holes: bool = True
    hole_fill_max_area: int = 0

    def validate(self) -> None:
        if not isinstance(self.hole_fill_max_area, int) or self.hole_fill_max_area < 0:
            raise ConfigError(
                f'expected hole_fill_max_area >= 0 (pixels, 0 = off), got'
                f' {self.hole_fill_max_area!r}'
            )


@dataclass(frozen=True)
class Alignment:
    """One aligned frame.

    depth_mm: (Hc, Wc) uint16, Z in the RGB frame in millimetres, 0 = invalid.
    source_index: (Hc, Wc) int32, the linear index ``row * W + col`` of the depth (IR) pixel
    each RGB pixel took its value from, -1 where none.
    ir_shape: (H, W) of the depth image it came from.
    """

    depth_mm: np.ndarray
    source_index: np.ndarray
    ir_shape: tuple[int, int]

    def image(self, img_ir: np.ndarray, fill: float = 0) -> np.ndarray:
        """Register an image of the IR frame through this mapping (see :func:`register_image`)."""
        return register_image(img_ir, self.source_index, self.ir_shape, fill)

    @property
    def valid(self) -> np.ndarray:
        """(Hc, Wc) bool, pixels with aligned depth."""
        return self.depth_mm > 0


@dataclass
class _Rays:
    """Undistorted IR rays turned into the RGB frame, (A, B, C) = R (a, b, 1), flat float32.

    A depth z (mm) along a ray is the RGB-frame point (z A + tx, z B + ty, z C + tz); with
    w = 1 / z its normalised coordinates are x = (A + tx w) / (C + tz w), y = (B + ty w) /
    (C + tz w), and its Z is z (C + tz w). Rays pointing behind the RGB camera hold NaN.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray

    def take(self, idx: np.ndarray) -> _Rays:
        return _Rays(np.take(self.a, idx), np.take(self.b, idx), np.take(self.c, idx))

    def block(self, s: int, e: int) -> _Rays:
        return _Rays(self.a[s:e], self.b[s:e], self.c[s:e])


def _rays_in_rgb(xy: np.ndarray, ext: Extrinsics) -> _Rays:
    """xy: (..., 2) undistorted IR normalised coordinates -> flat float32 :class:`_Rays`."""
    r = ext.R
    a = xy[..., 0].ravel()
    b = xy[..., 1].ravel()
    big_c = r[2, 0] * a + r[2, 1] * b + r[2, 2]
    behind = ~(big_c > 1e-6)
    big_a = r[0, 0] * a + r[0, 1] * b + r[0, 2]
    big_a[behind] = np.nan
    big_b = r[1, 0] * a + r[1, 1] * b + r[1, 2]
    f32 = np.float32
    return _Rays(big_a.astype(f32), big_b.astype(f32), big_c.astype(f32))


def _undistorted_grid(model: CameraModel, us: np.ndarray, vs: np.ndarray, what: str
                      ) -> np.ndarray:
    """(len(vs), len(us), 2) undistorted normalised coordinates of pixel positions, checked to
    round-trip (a coarse grid with the borders first, so a bad model fails fast)."""

    def undistort(uu: np.ndarray, vv: np.ndarray) -> np.ndarray:
        u, v = np.meshgrid(uu, vv)
        px = np.stack([u, v], axis=-1)
        xy = model.undistort_pixels(px)
        i = model.intrinsics
        xy_d = np.stack([(px[..., 0] - i.cx) / i.fx, (px[..., 1] - i.cy) / i.fy], axis=-1)
        err = np.abs(distort_normalized(xy, model.distortion) - xy_d)
        worst = float(np.max(np.nan_to_num(err, nan=np.inf), initial=0.0))
        if not worst < 1e-6:
            raise CalibrationError(
                f'expected a distortion of camera {model.name!r} that is invertible over its'
                f' {what}, got a round-trip error of {worst:.3g} (normalised units)'
            )
        return xy

    if not model.distortion.is_zero:
        undistort(np.unique(np.r_[us[::16], us[-1]]), np.unique(np.r_[vs[::16], vs[-1]]))
    return undistort(us, vs)


class _Projector:
    """Projection of RGB-frame rays into RGB pixels, distortion included, in place (float32).

    Constants fold the focal lengths into the distortion polynomial; ``ox``, ``oy`` are added
    to the pixel coordinates (padding, +0.5 for rounding by truncation).
    """

    def __init__(self, rgb: CameraModel, ox: float, oy: float) -> None:
        i, d = rgb.intrinsics, rgb.distortion
        c = d.coeffs
        fx, fy = i.fx, i.fy
        self.rational = d.model is DistortionModel.RATIONAL_POLYNOMIAL
        self.num = [fx * k for k in (c[4], c[1], c[0])]  # Horner on r2: fx (k3, k2, k1), + fx
        self.den = [c[7], c[6], c[5]] if self.rational else [0.0, 0.0, 0.0]
        self.fx = fx
        self.sy = fy / fx
        self.p1, self.p2 = c[2], c[3]
        self.tangential = self.p1 != 0.0 or self.p2 != 0.0
        self.radial = any(self.num) or any(self.den)
        self.cx = i.cx + ox
        self.cy = i.cy + oy

    def __call__(self, x: np.ndarray, y: np.ndarray, u: np.ndarray, v: np.ndarray,
                 t1: np.ndarray, t2: np.ndarray, t3: np.ndarray) -> None:
        """x, y: normalised (modified); u, v: outputs; t1-t3: temporaries (same length)."""
        fx = self.fx
        if self.radial or self.tangential:
            r2 = t1
            np.multiply(x, x, out=r2)
            np.multiply(y, y, out=t2)
            np.add(r2, t2, out=r2)
            m = t2  # fx * radial factor
            _horner(r2, self.num, fx, m)
            if self.rational:
                _horner(r2, self.den, 1.0, t3)
                np.divide(m, t3, out=m)
            if self.tangential:
                # u = fx (x rad + 2 p1 x y + p2 (r2 + 2 x^2)) = x (m + 2 fx q) + fx p2 r2,
                # v = fy (y rad + p1 (r2 + 2 y^2) + 2 p2 x y) = sy (y (m + 2 fx q) + fx p1 r2),
                # with q = p1 y + p2 x.
                np.multiply(y, 2.0 * fx * self.p1, out=t3)
                np.add(m, t3, out=m)
                np.multiply(x, 2.0 * fx * self.p2, out=t3)
                np.add(m, t3, out=m)
                np.multiply(x, m, out=u)
                np.multiply(r2, fx * self.p2, out=t3)
                np.add(u, t3, out=u)
                np.multiply(y, m, out=v)
                np.multiply(r2, fx * self.p1, out=t3)
                np.add(v, t3, out=v)
            else:
                np.multiply(x, m, out=u)
                np.multiply(y, m, out=v)
        else:
            np.multiply(x, fx, out=u)
            np.multiply(y, fx, out=v)
        np.add(u, self.cx, out=u)
        if self.sy != 1.0:
            np.multiply(v, self.sy, out=v)
        np.add(v, self.cy, out=v)


def _horner(r2: np.ndarray, coeffs: list[float], const: float, out: np.ndarray) -> None:
    """out = const + r2 (c2 + r2 (c1 + r2 c0)) for coeffs [c0, c1, c2] (leading zeros skipped)."""
    cs = list(coeffs)
    while cs and cs[0] == 0.0:
        cs.pop(0)
    if not cs:
        out.fill(const)
        return
    np.multiply(r2, cs[0], out=out)
    for c in cs[1:]:
        np.add(out, c, out=out)
        np.multiply(out, r2, out=out)
    np.add(out, const, out=out)


@dataclass(frozen=True)
class _Shift:
    """The translation (mm) as float32 scalars. A zero tx becomes 1e-30 (exact to 1e-30 in
    normalised units) so that an invalid depth (w = inf) always yields NaN coordinates."""

    tx: np.float32
    ty: np.float32
    tz: np.float32

    @classmethod
    def of(cls, ext: Extrinsics) -> _Shift:
        t = ext.t * 1000.0
        return cls(np.float32(t[0] if t[0] != 0.0 else 1e-30), np.float32(t[1]),
                   np.float32(t[2]))


def _normalised(d: np.ndarray, rays: _Rays, sh: _Shift, x: np.ndarray, y: np.ndarray,
                w: np.ndarray, den: np.ndarray) -> None:
    """RGB normalised coordinates (x, y) of depth d (uint16 mm or float mm) along rays, and
    ``den`` = C + tz w (Z_rgb = d den). x or y is NaN where d == 0 (w = inf): with tz != 0,
    den = inf and x = (A + tx inf) * 0; with tz == 0, den = NaN."""
    np.divide(np.float32(1.0), d, out=w)
    np.multiply(w, sh.tz, out=den)
    np.add(den, rays.c, out=den)
    np.multiply(w, sh.tx, out=x)
    np.add(x, rays.a, out=x)
    np.multiply(w, sh.ty, out=y)
    np.add(y, rays.b, out=y)
    np.divide(np.float32(1.0), den, out=w)  # w is free now
    np.multiply(x, w, out=x)
    np.multiply(y, w, out=y)


class DepthToColor:
    """Aligns depth (and images of the IR frame) to the RGB camera.

    Built once per calibration: ``DepthToColor(ir_model, rgb_model, T_rgb_from_ir, options)``
    validates the models (:class:`CalibrationError`) and precomputes the per-pixel rays; a
    frame then costs a few vectorised operations. :meth:`matches` tells a node whether a new
    camera_info / extrinsics needs a rebuild. Calls are serialised by a lock (the aligner keeps
    per-frame buffers), so one instance may be shared between threads.
    """

    def __init__(self, ir_model: CameraModel, rgb_model: CameraModel,
                 T_rgb_from_ir: Extrinsics, options: D2COptions | None = None) -> None:
        options = options or D2COptions()
        for what, check in (('IR camera', ir_model.validate), ('RGB camera', rgb_model.validate),
                            ('T_rgb_from_ir', T_rgb_from_ir.validate)):
            try:
                check()
            except CalibrationError as exc:
                raise CalibrationError(f'{what}: {exc}') from None
        options.validate()
        self.ir_model = ir_model
        self.rgb_model = rgb_model
        self.T_rgb_from_ir = T_rgb_from_ir
        self.options = options
        self.last: Alignment | None = None
        self._lock = threading.Lock()
        w, h = ir_model.width, ir_model.height
        wc, hc = rgb_model.width, rgb_model.height
        self._n = n = w * h
        self._shift = _Shift.of(T_rgb_from_ir)
        centres = _undistorted_grid(ir_model, np.arange(w, dtype=np.float64),
                                    np.arange(h, dtype=np.float64), 'image')
        self._rays = _rays_in_rgb(centres, T_rgb_from_ir)
        corners = _undistorted_grid(ir_model, np.arange(w + 1, dtype=np.float64) - 0.5,
                                    np.arange(h + 1, dtype=np.float64) - 0.5, 'pixel corners')
        self._corner_rays = _rays_in_rgb(corners, T_rgb_from_ir)
        self._proj_inner = _Projector(rgb_model, 0.0, 0.0)
        # Which depth pixels' footprints can reach an RGB pixel centre other than their direct
        # hit (extent >= 0.5 px from the projected centre), and how far (reach, px).
        self._footprint_idx, self._footprint_table, half = self._footprint_pixels()
        self._reach = int(math.ceil(min(half, _MAX_FOOTPRINT_HALF) + _FOOTPRINT_MARGIN + 0.5))
        pad = 2 * self._reach + 3  # footprint spans (<= 2 reach + 1) never leave the canvas
        self._pad = pad
        self._wp, self._hp = wc + 2 * pad, hc + 2 * pad
        # Centre projection: padded canvas coordinates, +0.5 so that truncation rounds.
        self._proj = _Projector(rgb_model, pad + 0.5, pad + 0.5)
        # Raw depths whose RGB-frame Z falls outside [0.5, 65535.49] mm (the uint16 range)
        # are dropped; nearly never present, so the frame's range is checked first.
        t_mm = T_rgb_from_ir.t * 1000.0
        c = self._rays.c[np.isfinite(self._rays.a)]
        cmin = float(c.min()) if c.size else 1.0
        cmax = float(c.max()) if c.size else 1.0
        self._d_min = max(1, math.ceil((0.5 - t_mm[2]) / cmin))
        self._d_max = min(65535, math.floor((65535.49 - t_mm[2]) / cmax))
        # Keys (z_mm << 32) | source: the source word is fixed, z is written per frame.
        self._key = np.empty(n, np.int64)
        words = self._key.view(np.int32)
        lo_word, hi_word = (words[0::2], words[1::2]) if _LITTLE else (words[1::2], words[0::2])
        lo_word[:] = np.arange(n, dtype=np.int32)
        self._key_hi = hi_word
        self._pidx = np.empty(n, np.int64)
        self._holes = np.zeros((self._hp, self._wp), np.uint8)
        # projected centres (padded canvas coordinates + 0.5), kept for the footprints
        m = n if self._footprint_idx.size else 0
        self._u, self._v = np.empty(m, np.float32), np.empty(m, np.float32)

    # -- calibration ------------------------------------------------------------------------

    def matches(self, ir_model: CameraModel, rgb_model: CameraModel,
                T_rgb_from_ir: Extrinsics, options: D2COptions | None = None) -> bool:
        """True when this aligner was built for exactly this calibration (no rebuild needed)."""
        return (ir_model == self.ir_model and rgb_model == self.rgb_model
                and T_rgb_from_ir == self.T_rgb_from_ir
                and (options is None or options == self.options))

    @property
    def ir_shape(self) -> tuple[int, int]:
        return self.ir_model.height, self.ir_model.width

    @property
    def rgb_shape(self) -> tuple[int, int]:
        return self.rgb_model.height, self.rgb_model.width

    @property
    def footprint_fraction(self) -> float:
        """Fraction of depth pixels whose footprint can fill a pixel beyond their direct hit
        (0: the RGB camera nowhere samples more finely; the footprint pass costs nothing)."""
        return self._footprint_idx.size / self._n

    def _corners(self, d: np.ndarray, idx: np.ndarray) -> list:
        """Projected centre (u, v) and top-left / bottom-right corners ((u, v), (u, v)) of
        depth pixels ``idx`` (flat) at depths d (mm, float32), inner RGB pixel coordinates."""
        k = idx.size
        f32 = np.float32
        tmp = [np.empty(k, f32) for _ in range(7)]
        w = self.ir_model.width
        tl = idx + idx // w  # top-left corner index in the (H + 1) x (W + 1) corner grid
        out = []
        for rays in (self._rays.take(idx), self._corner_rays.take(tl),
                     self._corner_rays.take(tl + (w + 2))):
            x, y, ww, den = tmp[:4]
            _normalised(d, rays, self._shift, x, y, ww, den)
            u, v = np.empty(k, f32), np.empty(k, f32)
            self._proj_inner(x, y, u, v, *tmp[4:7])
            out.append((u, v))
        (u, v), tl_uv, br_uv = out
        return [u, v, tl_uv, br_uv]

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

    # -- frames -----------------------------------------------------------------------------

    def _check_depth(self, depth_mm: np.ndarray) -> np.ndarray:
        d = np.asarray(depth_mm)
        if d.dtype != np.uint16 or d.shape != self.ir_shape:
            h, w = self.ir_shape
            raise ImageFormatError(
                f'expected depth as uint16 millimetres of shape (H, W) = ({h}, {w}) (the IR'
                f' camera model), got {d.dtype} {d.shape}'
            )
        d = np.ascontiguousarray(d)
        bad = int(d.max()) > self._d_max
        if self._d_min > 1:
            bad = bad or cv2.countNonZero(cv2.inRange(d, 1, self._d_min - 1)) > 0
        if bad:
            d = d.copy()
            d[(d < self._d_min) | (d > self._d_max)] = 0
        return d.reshape(-1)

    def align(self, depth_mm: np.ndarray) -> Alignment:
        """Align one depth frame.

        depth_mm: (H, W) uint16 millimetres in the IR frame, 0 = invalid. Returns an
        :class:`Alignment` (aligned depth (Hc, Wc) uint16 mm, Z in the RGB frame, and the
        per-pixel source index for :func:`register_image`); also kept as :attr:`last`.
        """
        d = self._check_depth(depth_mm)
        hc, wc = self.rgb_shape
        p = self._pad
        splat = self.options.fill_upsampling_holes and self._footprint_idx.size > 0
        with self._lock, np.errstate(divide='ignore', invalid='ignore', over='ignore'):
            canvas = self._direct(d, keep_centres=splat)
            words = canvas[:-1].view(np.int32)
            lo, hi = (words[0::2], words[1::2]) if _LITTLE else (words[1::2], words[0::2])
            crop = (slice(p, p + hc), slice(p, p + wc))
            hi = hi.reshape(self._hp, self._wp)
            if splat:
                self._fill_footprints(d, canvas, hi[crop] == _NO_HIT_Z)
            depth = hi[crop].astype(np.uint16)  # no hit: 0x10000 -> 0
            src = lo.reshape(self._hp, self._wp)[crop].copy()
        if self.options.hole_fill_max_area > 0:
            depth, src = _fill_small_holes(depth, src, self.options.hole_fill_max_area)
        result = Alignment(depth, src, self.ir_shape)
        self.last = result
        return result

    def align_depth(self, depth_mm: np.ndarray) -> np.ndarray:
        """(H, W) uint16 mm -> (Hc, Wc) uint16 mm aligned depth; the mapping is kept in
        :attr:`last` for :meth:`align_image`."""
        return self.align(depth_mm).depth_mm

    def align_image(self, img_ir: np.ndarray, alignment: Alignment | None = None,
                    fill: float = 0) -> np.ndarray:
        """Register an image of the IR frame ((H, W) or (H, W, C), any dtype) to the RGB frame
        through the mapping of ``alignment`` (default: the last :meth:`align`)."""
        a = alignment or self.last
        if a is None:
            raise ImageFormatError('expected a depth frame aligned first, got none')
        return a.image(img_ir, fill)

    def point_cloud(self, alignment: Alignment | np.ndarray | None = None) -> np.ndarray:
        """Organised (Hc, Wc, 3) float32 point cloud (m) of an alignment in the RGB frame."""
        a = alignment if alignment is not None else self.last
        if a is None:
            raise ImageFormatError('expected a depth frame aligned first, got none')
        depth = a.depth_mm if isinstance(a, Alignment) else a
        return point_cloud(depth, self.rgb_model)

    # -- internals --------------------------------------------------------------------------

    def _direct(self, d: np.ndarray, keep_centres: bool = False) -> np.ndarray:
        """Forward-project every depth pixel and z-buffer it into the padded canvas (flat
        int64 keys). Points outside the padded canvas, and invalid ones (NaN coordinates),
        are clamped onto its outer ring, which is cropped away."""
        n = self._n
        wp, hp = self._wp, self._hp
        canvas = np.full(wp * hp + 1, _EMPTY, np.int64)
        m = min(_BLOCK, n)
        f32 = np.float32
        x, y, w, den, u, v, t1, t2, t3 = (np.empty(m, f32) for _ in range(9))
        ui, vi = np.empty(m, np.int32), np.empty(m, np.int32)
        umax, vmax, zero, half = f32(wp - 0.5), f32(hp - 0.5), f32(0.0), f32(0.5)
        proj, sh = self._proj, self._shift
        for st in range(0, n, m):
            e = min(st + m, n)
            k = e - st
            if k != m:
                x, y, w, den, u, v, t1, t2, t3 = (a[:k] for a in (x, y, w, den, u, v, t1, t2, t3))
                ui, vi = ui[:k], vi[:k]
            db = d[st:e]
            if keep_centres:
                u, v = self._u[st:e], self._v[st:e]
            _normalised(db, self._rays.block(st, e), sh, x, y, w, den)
            proj(x, y, u, v, t1, t2, t3)
            # clamp into the padded canvas (NaN -> 0); truncation rounds (+0.5 is in cx, cy)
            np.fmax(u, zero, out=u)
            np.fmin(u, umax, out=u)
            np.fmax(v, zero, out=v)
            np.fmin(v, vmax, out=v)
            np.copyto(ui, u, casting='unsafe')
            np.copyto(vi, v, casting='unsafe')
            pidx = self._pidx[st:e]
            np.multiply(vi, wp, out=pidx)
            np.add(pidx, ui, out=pidx)
            # z in the RGB frame, rounded: trunc(d (C + tz w) + 0.5), the key's high word
            np.multiply(den, db, out=den)
            np.add(den, half, out=den)
            np.copyto(self._key_hi[st:e], den, casting='unsafe')
            np.minimum.at(canvas, pidx, self._key[st:e])
        return canvas

    def _fill_footprints(self, d: np.ndarray, canvas: np.ndarray, hole: np.ndarray) -> None:
        """Z-buffer the footprints of depth pixels into the RGB pixels that no depth pixel hits
        directly (``hole``, (Hc, Wc) bool), in place on the padded canvas.

        Only depth pixels that can reach beyond their direct hit, and whose direct hit lies
        within reach of a hole, are splatted. Rectangles are grown by _FOOTPRINT_MARGIN px:
        each footprint is projected at its own pixel's depth, so neighbours on a slanted
        surface leave sub-pixel parallax gaps (~f |t| dz / z^2) that would read as holes.
        """
        if not hole.any():
            return
        hc, wc = self.rgb_shape
        p, r = self._pad, self._reach
        holes = self._holes
        holes[p:p + hc, p:p + wc] = hole  # the padding stays 0: never a target
        near = cv2.dilate(holes, np.ones((2 * r + 1, 2 * r + 1), np.uint8)).ravel()
        # invalid depth sits on the canvas' outer ring, never near a hole
        fp = self._footprint_idx
        pos = np.flatnonzero(near[self._pidx[fp]])
        if pos.size == 0:
            return
        targets = np.append(holes.ravel(), np.uint8(0)).view(bool)  # + the dummy cell
        if fp.size == self._n and pos.size > 0.5 * fp.size:
            # every pixel can splat and most are near a hole (the RGB camera samples more
            # finely everywhere): contiguous slices instead of gathers
            blocks = [slice(st, min(st + _BLOCK, fp.size)) for st in range(0, fp.size, _BLOCK)]
        else:
            blocks = [pos[st:st + _BLOCK] for st in range(0, pos.size, _BLOCK)]
        for b in blocks:
            self._splat(b, d, targets, canvas)

    def _splat(self, pos: np.ndarray | slice, d: np.ndarray, targets: np.ndarray,
               canvas: np.ndarray) -> None:
        """Z-buffer the footprints of the depth pixels ``_footprint_idx[pos]`` into the flat
        padded canvas at the cells where ``targets`` is set (its last cell is a dummy).
        Invalid depth pixels in a slice are harmless: their centres sit on the outer ring."""
        r, wp, hp = self._reach, self._wp, self._hp
        dummy = targets.size - 1
        f32 = np.float32
        if isinstance(pos, slice):  # _footprint_idx is the identity
            cand = pos
            tab = self._footprint_table[:, pos]
            off = tab[:4].copy()
            uc, vc, key = self._u[pos], self._v[pos], self._key[pos]
        else:
            cand = self._footprint_idx[pos]
            tab = self._footprint_table
            off = np.stack([np.take(tab[i], pos) for i in range(4)])
            tab = np.stack([np.take(tab[i], pos) for i in range(4, 8)])
            uc, vc, key = (np.take(a, cand) for a in (self._u, self._v, self._key))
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


def _fill_small_holes(depth: np.ndarray, src: np.ndarray, max_area: int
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


# ------------------------------------------------------------------------------- images

def register_image(img_ir: np.ndarray, source_index: np.ndarray,
                   ir_shape: tuple[int, int] | None = None, fill: float = 0) -> np.ndarray:
    """Resample an image of the IR frame into the RGB frame through an alignment's mapping.

    img_ir: (H, W) or (H, W, C), any dtype (uint8, uint16, float...). source_index: (Hc, Wc)
    int, IR linear index per RGB pixel, -1 where none. Returns (Hc, Wc[, C]) of img_ir's dtype
    with ``fill`` where the mapping has no source.
    """
    img = np.asarray(img_ir)
    if ir_shape is not None and img.shape[:2] != tuple(ir_shape):
        raise ImageFormatError(
            f'expected an image of the IR frame, shape ({ir_shape[0]}, {ir_shape[1]}[, C]),'
            f' got {img.shape}'
        )
    if img.ndim not in (2, 3):
        raise ImageFormatError(f'expected an (H, W) or (H, W, C) image, got shape {img.shape}')
    n = img.shape[0] * img.shape[1]
    flat = img.reshape(n, -1)
    ext = np.empty((n + 1, flat.shape[1]), img.dtype)
    ext[:n] = flat
    ext[n] = fill  # source -1 picks this row
    out = ext[source_index]
    return out.reshape(source_index.shape + img.shape[2:])


def make_rgbi(rgb: np.ndarray, ir_aligned: np.ndarray, ir_bits: int = 16) -> np.ndarray:
    """The 4-channel unit the FAS models consume: (Hc, Wc, 4) uint8, channels R, G, B, IR960.

    rgb: (Hc, Wc, 3) uint8. ir_aligned: (Hc, Wc) uint8, or uint16 holding ``ir_bits``
    significant bits (16: full range; 10: a 10-bit sensor), scaled to 8 bits by a shift.
    """
    rgb = np.asarray(rgb)
    ir = np.asarray(ir_aligned)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ImageFormatError(f'expected rgb (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}')
    if ir.shape != rgb.shape[:2]:
        raise ImageFormatError(
            f'expected the aligned IR at the RGB size {rgb.shape[:2]}, got {ir.shape}'
        )
    if ir.dtype == np.uint16:
        if not 8 <= ir_bits <= 16:
            raise ConfigError(f'expected ir_bits in [8, 16], got {ir_bits}')
        ir = np.minimum(ir >> (ir_bits - 8), 255).astype(np.uint8)
    elif ir.dtype != np.uint8:
        raise ImageFormatError(f'expected the aligned IR as uint8 or uint16, got {ir.dtype}')
    out = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2RGBA)
    out[..., 3] = ir
    return out


# ---------------------------------------------------------------------------- point cloud

@dataclass(frozen=True)
class PointFieldSpec:
    """One field of a sensor_msgs/PointCloud2 (datatype 7 = PointField.FLOAT32)."""

    name: str
    offset: int
    datatype: int = 7
    count: int = 1


POINT_FIELDS = (PointFieldSpec('x', 0), PointFieldSpec('y', 4), PointFieldSpec('z', 8),
                PointFieldSpec('rgb', 12), PointFieldSpec('ir', 16))
POINT_STEP = 20
CLOUD_DTYPE = np.dtype({'names': [f.name for f in POINT_FIELDS],
                        'formats': [np.float32] * len(POINT_FIELDS),
                        'offsets': [f.offset for f in POINT_FIELDS],
                        'itemsize': POINT_STEP})


def point_cloud(aligned_depth_mm: np.ndarray, rgb_model: CameraModel) -> np.ndarray:
    """Organised point cloud of aligned depth in the RGB frame.

    aligned_depth_mm: (Hc, Wc) uint16 mm, 0 = invalid. Every pixel centre is unprojected with
    the RGB model (undistorted) and its Z. Returns (Hc, Wc, 3) float32 metres, NaN where the
    depth is invalid.
    """
    d = np.asarray(aligned_depth_mm)
    if d.dtype != np.uint16 or d.shape != (rgb_model.height, rgb_model.width):
        raise ImageFormatError(
            f'expected aligned depth uint16 of shape ({rgb_model.height}, {rgb_model.width}),'
            f' got {d.dtype} {d.shape}'
        )
    rays = _rays32(rgb_model)
    z = d.astype(np.float32) * np.float32(0.001)
    z[d == 0] = np.nan
    out = np.empty(d.shape + (3,), np.float32)
    np.multiply(rays[..., 0], z, out=out[..., 0])
    np.multiply(rays[..., 1], z, out=out[..., 1])
    out[..., 2] = z
    return out


_RAYS32: dict[tuple, np.ndarray] = {}


def _rays32(model: CameraModel) -> np.ndarray:
    key = (model.intrinsics, model.distortion)
    rays = _RAYS32.get(key)
    if rays is None:
        if len(_RAYS32) >= 8:
            _RAYS32.clear()
        rays = model.pixel_rays().astype(np.float32)
        _RAYS32[key] = rays
    return rays


def pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 -> (...) float32 whose bits are ``r << 16 | g << 8 | b`` (PCL / ROS)."""
    rgb = np.asarray(rgb)
    if _LITTLE and rgb.ndim == 3 and rgb.dtype == np.uint8 and rgb.shape[2] == 3:
        r, g, b = cv2.split(np.ascontiguousarray(rgb))  # bytes b, g, r, 0 = the uint32
        return cv2.merge([b, g, r, np.zeros_like(r)]).view(np.float32)[..., 0]
    c = rgb.astype(np.uint32)
    packed = (c[..., 0] << 16) | (c[..., 1] << 8) | c[..., 2]
    return packed.view(np.float32)


def pack_point_cloud(points: np.ndarray, rgb: np.ndarray, ir: np.ndarray) -> np.ndarray:
    """Pack an organised cloud for a sensor_msgs/PointCloud2.

    points: (H, W, 3) float32 m (NaN = invalid); rgb: (H, W, 3) uint8; ir: (H, W) uint8,
    uint16 or float. Returns an (H, W) structured array of :data:`CLOUD_DTYPE` (x, y, z, rgb,
    ir float32 at offsets 0, 4, 8, 12, 16; point_step 20, host byte order): the message takes
    ``height=H, width=W, fields=POINT_FIELDS, point_step=20, row_step=20 * W,
    is_dense=False, data=cloud.tobytes()``.
    """
    pts = np.asarray(points)
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise ImageFormatError(f'expected points (H, W, 3), got {pts.shape}')
    hw = pts.shape[:2]
    rgb = np.asarray(rgb)
    ir = np.asarray(ir)
    if rgb.shape != hw + (3,) or rgb.dtype != np.uint8:
        raise ImageFormatError(f'expected rgb {hw + (3,)} uint8, got {rgb.dtype} {rgb.shape}')
    if ir.shape != hw:
        raise ImageFormatError(f'expected ir of shape {hw}, got {ir.shape}')
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    chans = [*cv2.split(pts), pack_rgb(rgb), np.ascontiguousarray(ir, dtype=np.float32)]
    return cv2.merge(chans).view(CLOUD_DTYPE)[..., 0]  # (H, W, 5) float32 = (H, W) records


@dataclass(frozen=True, eq=False)
class AlignedFrame:
    """One capture registered to the RGB camera: aligned depth (uint16 mm), IR, RGBI."""

    alignment: Alignment
    depth_mm: np.ndarray
    ir: np.ndarray
    rgbi: np.ndarray


def align_frame(aligner: DepthToColor, depth_mm: np.ndarray, ir: np.ndarray, rgb: np.ndarray,
                ir_bits: int = 10) -> AlignedFrame:
    """What d2c_aligner publishes for a capture (and ``stereofas process`` writes).

    depth_mm: (H, W) uint16 in the IR frame; ir: (H, W) uint8 / uint16 (``ir_bits``
    significant bits); rgb: (Hc, Wc, 3) uint8 RGB. Raises ImageFormatError on sizes that do
    not fit the aligner's cameras.
    """
    if ir.shape != depth_mm.shape:
        raise ImageFormatError(f'expected the IR image at the depth size {depth_mm.shape},'
                               f' got {ir.shape}')
    if rgb.shape[:2] != aligner.rgb_shape:
        raise ImageFormatError(f'expected the RGB image at its camera_info size'
                               f' {aligner.rgb_shape[1]}x{aligner.rgb_shape[0]}, got'
                               f' {rgb.shape[1]}x{rgb.shape[0]}')
    al = aligner.align(depth_mm)
    ir_al = al.image(ir)
    rgbi = make_rgbi(rgb, ir_al, 8 if ir_al.dtype == np.uint8 else ir_bits)
    return AlignedFrame(al, al.depth_mm, ir_al, rgbi)
