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
inside the rectangle they span, grown by 0.1 px (see :class:`.holes.Footprints`), take its value,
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
polynomial with the focal lengths folded in). A frame then costs one compiled loop over the
depth pixels for the projection (float32, numpy's arithmetic) and one for the z-buffer over
64-bit keys ``(z_mm << 32) | source_index`` (:mod:`.kernels`, numba; no interpreter lock
held), and the footprints' loop where they apply. Rebuild the aligner (or check
:meth:`DepthToColor.matches`) when the calibration changes.
"""

from __future__ import annotations

import math
import sys
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from stereofas_ros.align.cloud import point_cloud
from stereofas_ros.align.holes import Footprints, fill_small_holes
from stereofas_ros.align.images import register_image
from stereofas_ros.align.projection import (
    Shift,
    rays_in_rgb,
    undistorted_grid,
)
from stereofas_ros.camera import CameraModel, Extrinsics
from stereofas_ros.errors import CalibrationError, ConfigError, ImageFormatError

_NO_HIT_Z = 0x10000  # z field of an empty key: wraps to 0 as uint16
_EMPTY = (_NO_HIT_Z << 32) | 0xFFFFFFFF  # empty z-buffer cell: z -> 0, source -> -1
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
        """Raise :class:`ConfigError` on a bad value."""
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
        self._n = n = w * h
        self._shift = Shift.of(T_rgb_from_ir)
        centres = undistorted_grid(ir_model, np.arange(w, dtype=np.float64),
                                   np.arange(h, dtype=np.float64), 'image')
        self._rays = rays_in_rgb(centres, T_rgb_from_ir)
        corners = undistorted_grid(ir_model, np.arange(w + 1, dtype=np.float64) - 0.5,
                                   np.arange(h + 1, dtype=np.float64) - 0.5, 'pixel corners')
        self._footprints = fp = Footprints(ir_model, rgb_model, self._rays,
                                           rays_in_rgb(corners, T_rgb_from_ir), self._shift)
        # the padded canvas, so that footprints never leave it
        pad = self._pad = fp.pad
        self._wp, self._hp = fp.wp, fp.hp
        # Centre projection: padded canvas coordinates, +0.5 so that truncation rounds.
        from stereofas_ros.align import kernels  # numba: only in a process that aligns

        self._kernels = kernels
        self._lens = kernels.lens_constants(rgb_model, pad + 0.5, pad + 0.5)
        # Raw depths whose RGB-frame Z falls outside [0.5, 65535.49] mm (the uint16 range)
        # are dropped; nearly never present, so the frame's range is checked first.
        t_mm = T_rgb_from_ir.t * 1000.0
        c = self._rays.c[np.isfinite(self._rays.a)]
        cmin = float(c.min()) if c.size else 1.0
        cmax = float(c.max()) if c.size else 1.0
        self._d_min = max(1, math.ceil((0.5 - t_mm[2]) / cmin))
        self._d_max = min(65535, math.floor((65535.49 - t_mm[2]) / cmax))
        # per frame: keys (z_mm << 32) | source, canvas cells, projected centres and Z + 0.5
        self._key = np.empty(n, np.int64)
        self._pidx = np.empty(n, np.int64)
        self._u, self._v, self._z = (np.empty(n, np.float32) for _ in range(3))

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
        return self._footprints.fraction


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
        splat = self.options.fill_upsampling_holes and self._footprints.idx.size > 0
        with self._lock, np.errstate(divide='ignore', invalid='ignore', over='ignore'):
            canvas = self._direct(d, keep_centres=splat)
            words = canvas[:-1].view(np.int32)
            lo, hi = (words[0::2], words[1::2]) if _LITTLE else (words[1::2], words[0::2])
            crop = (slice(p, p + hc), slice(p, p + wc))
            hi = hi.reshape(self._hp, self._wp)
            if splat:
                self._footprints.fill(d, canvas, hi[crop] == _NO_HIT_Z, self._pidx, self._key)
            depth = hi[crop].astype(np.uint16)  # no hit: 0x10000 -> 0
            src = lo.reshape(self._hp, self._wp)[crop].copy()
        if self.options.hole_fill_max_area > 0:
            depth, src = fill_small_holes(depth, src, self.options.hole_fill_max_area)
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
        are clamped onto its outer ring, which is cropped away. ``keep_centres``: the
        projected centres go to the footprints (their pass reads them)."""
        wp, hp = self._wp, self._hp
        canvas = np.full(wp * hp + 1, _EMPTY, np.int64)
        u, v = (self._footprints.u, self._footprints.v) if keep_centres else (self._u, self._v)
        r, sh, f32 = self._rays, self._shift, np.float32
        self._kernels.project(d, r.a, r.b, r.c, sh.tx, sh.ty, sh.tz, self._lens, True,
                              f32(wp - 0.5), f32(hp - 0.5), u, v, self._z)
        self._kernels.zbuffer(u, v, self._z, wp, canvas, self._key, self._pidx)
        return canvas
