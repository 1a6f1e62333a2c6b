"""The geometry of D2C that does not change per frame: undistorted IR rays turned into the
RGB frame, the RGB projection with its distortion (float32, in place), and the normalised
RGB coordinates of a depth along a ray."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereofas_ros.camera import CameraModel, DistortionModel, Extrinsics, distort_normalized
from stereofas_ros.errors import CalibrationError

BLOCK = 32768
"""Pixels per block of the vectorised passes: float32 temporaries of 128 kB stay in L1/L2."""


@dataclass
class Rays:
    """Undistorted IR rays turned into the RGB frame, (A, B, C) = R (a, b, 1), flat float32.

    A depth z (mm) along a ray is the RGB-frame point (z A + tx, z B + ty, z C + tz); with
    w = 1 / z its normalised coordinates are x = (A + tx w) / (C + tz w), y = (B + ty w) /
    (C + tz w), and its Z is z (C + tz w). Rays pointing behind the RGB camera hold NaN.
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray

    def take(self, idx: np.ndarray) -> Rays:
        """The rays of the flat pixel indices ``idx``."""
        return Rays(np.take(self.a, idx), np.take(self.b, idx), np.take(self.c, idx))

    def block(self, s: int, e: int) -> Rays:
        """The rays of pixels ``s:e`` (views)."""
        return Rays(self.a[s:e], self.b[s:e], self.c[s:e])


def rays_in_rgb(xy: np.ndarray, ext: Extrinsics) -> Rays:
    """xy: (..., 2) undistorted IR normalised coordinates -> flat float32 :class:`Rays`."""
    r = ext.R
    a = xy[..., 0].ravel()
    b = xy[..., 1].ravel()
    big_c = r[2, 0] * a + r[2, 1] * b + r[2, 2]
    behind = ~(big_c > 1e-6)
    big_a = r[0, 0] * a + r[0, 1] * b + r[0, 2]
    big_a[behind] = np.nan
    big_b = r[1, 0] * a + r[1, 1] * b + r[1, 2]
    f32 = np.float32
    return Rays(big_a.astype(f32), big_b.astype(f32), big_c.astype(f32))


def undistorted_grid(model: CameraModel, us: np.ndarray, vs: np.ndarray, what: str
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


class RgbProjector:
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
class Shift:
    """The translation (mm) as float32 scalars. A zero tx becomes 1e-30 (exact to 1e-30 in
    normalised units) so that an invalid depth (w = inf) always yields NaN coordinates."""

    tx: np.float32
    ty: np.float32
    tz: np.float32

    @classmethod
    def of(cls, ext: Extrinsics) -> Shift:
        """The translation of ``ext`` (metres) in millimetres."""
        t = ext.t * 1000.0
        return cls(np.float32(t[0] if t[0] != 0.0 else 1e-30), np.float32(t[1]),
                   np.float32(t[2]))


def normalised_coords(d: np.ndarray, rays: Rays, sh: Shift, x: np.ndarray, y: np.ndarray,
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
