"""The geometry of D2C that does not change per frame: undistorted IR rays turned into the
RGB frame and the translation as float32 (the per-frame projection along them is
:func:`.kernels.project`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stereofas_ros.camera import CameraModel, Extrinsics, distort_normalized
from stereofas_ros.errors import CalibrationError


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
