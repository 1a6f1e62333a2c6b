"""Pinhole camera with Brown ("plumb_bob") distortion, and rigid extrinsics.

Conventions (see DESIGN.md):

- Pixel coordinates are OpenCV's: the centre of the top-left pixel is (0, 0).
- Distortion coefficients are in OpenCV order ``[k1, k2, p1, p2, k3]`` (plumb_bob) or
  ``[k1, k2, p1, p2, k3, k4, k5, k6]`` (rational_polynomial). The paper's tables list
  (k1, k2, k3, p1, p2); convert with :func:`paper_order_to_opencv`.
- Extrinsics are named for their direction: ``T_rgb_from_ir`` maps a point in the IR camera's
  frame to the RGB camera's frame, ``X_rgb = R @ X_ir + t`` (metres).
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from stereofas_ros.contract import MAX_IMAGE_SIZE
from stereofas_ros.errors import CalibrationError

IDENTITY9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels, for an image of ``width`` x ``height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 camera matrix."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    @classmethod
    def from_K(cls, K: np.ndarray | Sequence[float], width: int, height: int) -> Intrinsics:
        k = np.asarray(K, dtype=np.float64).reshape(3, 3)
        if not np.all(np.isfinite(k)):
            raise CalibrationError(f'expected a finite K, got {k.ravel().tolist()}')
        if k[0, 1] != 0.0 or k[1, 0] != 0.0 or not np.array_equal(k[2], [0.0, 0.0, 1.0]):
            raise CalibrationError(
                f'expected K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got {k.ravel().tolist()}'
            )
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                   int(width), int(height))

    def scaled(self, width: int, height: int) -> Intrinsics:
        """The same camera at another resolution (binning / resampling of the whole sensor).

        Uses the pixel-centre convention: ``c' = (c + 0.5) * s - 0.5``, so a 2x2-binned image's
        pixel (0, 0) sits where the full-resolution pixels (0, 0)-(1, 1) meet.
        """
        sx = width / self.width
        sy = height / self.height
        return Intrinsics(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
            int(width), int(height),
        )

    def validate(self, max_size: int = MAX_IMAGE_SIZE) -> None:
        """Raise :class:`CalibrationError` unless all is finite, f > 0 and the size is in
        [1, ``max_size``] (the bound on what an image of this camera allocates)."""
        check_image_size(self.width, self.height, max_size, CalibrationError)
        vals = (self.fx, self.fy, self.cx, self.cy)
        if not all(math.isfinite(v) for v in vals):
            raise CalibrationError(f'expected finite intrinsics, got fx, fy, cx, cy = {vals}')
        if self.fx <= 0 or self.fy <= 0:
            raise CalibrationError(
                f'expected positive focal lengths, got fx={self.fx}, fy={self.fy}'
            )


def check_image_size(width: int, height: int, max_size: int = MAX_IMAGE_SIZE,
                     error: type[Exception] = CalibrationError) -> None:
    """Raise ``error`` unless 0 < width, height <= ``max_size`` (before anything of that
    size is allocated)."""
    if width <= 0 or height <= 0:
        raise error(f'expected a positive image size, got {width}x{height}')
    if width > max_size or height > max_size:
        raise error(f'expected an image size of at most {max_size}x{max_size}, got'
                    f' {width}x{height}')


class DistortionModel(enum.Enum):
    """The distortion models of ROS camera_info that the core implements."""

    PLUMB_BOB = 'plumb_bob'
    RATIONAL_POLYNOMIAL = 'rational_polynomial'

    @property
    def n_coeffs(self) -> int:
        return 5 if self is DistortionModel.PLUMB_BOB else 8


@dataclass(frozen=True)
class Distortion:
    """Brown distortion; ``coeffs`` in OpenCV order ``[k1, k2, p1, p2, k3(, k4, k5, k6)]``."""

    model: DistortionModel = DistortionModel.PLUMB_BOB
    coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def create(cls, model: str | DistortionModel, coeffs: Sequence[float]) -> Distortion:
        """Build and validate; an empty ``coeffs`` means no distortion."""
        try:
            m = DistortionModel(model) if isinstance(model, str) else model
        except ValueError:
            names = [x.value for x in DistortionModel]
            raise CalibrationError(
                f'expected distortion model in {names}, got {model!r}'
            ) from None
        c = tuple(float(x) for x in coeffs)
        if not c:
            c = (0.0,) * m.n_coeffs
        if m is DistortionModel.PLUMB_BOB and len(c) == 4:
            c = c + (0.0,)
        if len(c) != m.n_coeffs:
            raise CalibrationError(
                f'expected {m.n_coeffs} coefficients for {m.value}, got {len(c)}'
            )
        if not all(math.isfinite(x) for x in c):
            raise CalibrationError(f'expected finite distortion coefficients, got {c}')
        return cls(m, c)

    @property
    def is_zero(self) -> bool:
        return not any(self.coeffs)

    @property
    def array(self) -> np.ndarray:
        """(N,) float64 coefficients as OpenCV takes them."""
        return np.asarray(self.coeffs, dtype=np.float64)


def paper_order_to_opencv(k1: float, k2: float, k3: float, p1: float, p2: float) -> Distortion:
    """The paper's tables give (k1, k2, k3, p1, p2); OpenCV wants (k1, k2, p1, p2, k3)."""
    return Distortion.create(DistortionModel.PLUMB_BOB, (k1, k2, p1, p2, k3))


def distort_normalized(xy: np.ndarray, distortion: Distortion) -> np.ndarray:
    """Apply Brown distortion to normalised coordinates.

    xy: (..., 2) float, undistorted ``(X/Z, Y/Z)``. Returns (..., 2) float64 distorted ones.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if distortion.is_zero:
        return xy.copy()
    c = distortion.coeffs
    x = xy[..., 0]
    y = xy[..., 1]
    r2 = x * x + y * y
    radial = _radial(r2, distortion)
    p1, p2 = c[2], c[3]
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def _radial(r2: np.ndarray, distortion: Distortion) -> np.ndarray:
    """The radial factor of the distortion at squared radius ``r2``."""
    c = distortion.coeffs
    radial = 1.0 + r2 * (c[0] + r2 * (c[1] + r2 * c[4]))
    if distortion.model is DistortionModel.RATIONAL_POLYNOMIAL:
        radial = radial / (1.0 + r2 * (c[5] + r2 * (c[6] + r2 * c[7])))
    return radial


def _radial_start(xy_d: np.ndarray, distortion: Distortion) -> np.ndarray:
    """Where the Newton iteration of :func:`undistort_normalized` starts: each point's radius
    mapped back through the radial part alone, on the branch that rises from the centre.

    The radial map r -> r radial(r^2) of a strong distortion rises to a maximum and then
    folds back (through zero, to the opposite side), so points beyond the image have further
    preimages; started at the distorted coordinates near the fold, Newton can overshoot
    through the centre onto them. Bisection on [0, first maximum] cannot.
    """
    rd = np.linalg.norm(xy_d, axis=-1)
    top = max(2.0 * float(np.nanmax(rd, initial=0.0)), 1.0)
    r = np.linspace(0.0, top, 4097)
    g = r * _radial(r * r, distortion)
    falls = np.flatnonzero(np.diff(g) <= 0.0)
    hi = np.full(rd.shape, r[falls[0]] if falls.size else top)
    lo = np.zeros(rd.shape)
    for _ in range(48):
        mid = 0.5 * (lo + hi)
        below = mid * _radial(mid * mid, distortion) < rd
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    ru = 0.5 * (lo + hi)
    scale = np.divide(ru, rd, out=np.ones_like(rd), where=rd > 0.0)
    return xy_d * scale[..., None]


def undistort_normalized(
    xy_d: np.ndarray, distortion: Distortion, iterations: int = 50, tol: float = 1e-12
) -> np.ndarray:
    """Invert :func:`distort_normalized` by damped Newton iteration (numerical Jacobian).

    xy_d: (..., 2) distorted normalised coordinates. Returns (..., 2) float64 undistorted ones.
    It starts from the radial inverse on the branch rising from the centre
    (:func:`_radial_start`), and a step is only taken if it reduces the residual (else
    halved), so the iteration cannot cycle; converges to ~1e-12 wherever the distortion is
    invertible.
    """
    xy_d = np.asarray(xy_d, dtype=np.float64)
    if distortion.is_zero:
        return xy_d.copy()
    xy = _radial_start(xy_d, distortion)
    f = distort_normalized(xy, distortion) - xy_d
    h = 1e-7
    for _ in range(iterations):
        err = np.linalg.norm(f, axis=-1)
        if np.nanmax(err, initial=0.0) < tol:
            break
        fx = (distort_normalized(xy + [h, 0.0], distortion) - xy_d - f) / h
        fy = (distort_normalized(xy + [0.0, h], distortion) - xy_d - f) / h
        a, c = fx[..., 0], fx[..., 1]
        b, d = fy[..., 0], fy[..., 1]
        det = a * d - b * c
        det = np.where(np.abs(det) < 1e-15, 1e-15, det)
        step = np.stack([(d * f[..., 0] - b * f[..., 1]) / det,
                         (-c * f[..., 0] + a * f[..., 1]) / det], axis=-1)
        t = np.ones(err.shape)
        for _ in range(30):  # backtracking line search
            cand = xy - t[..., None] * step
            fc = distort_normalized(cand, distortion) - xy_d
            worse = np.linalg.norm(fc, axis=-1) > err
            if not worse.any():
                break
            t = np.where(worse, 0.5 * t, t)
        xy, f = cand, fc
    return xy


@dataclass(frozen=True)
class CameraModel:
    """A calibrated camera: intrinsics, distortion, and the ROS R / P matrices.

    ``rectification`` (9, row-major) and ``projection`` (12, row-major) are carried so that a
    camera_info or YAML round-trips; ``projection=None`` means ``[K | 0]``.
    """

    intrinsics: Intrinsics
    distortion: Distortion = field(default_factory=Distortion)
    name: str = 'camera'
    rectification: tuple[float, ...] = IDENTITY9
    projection: tuple[float, ...] | None = None

    @property
    def width(self) -> int:
        return self.intrinsics.width

    @property
    def height(self) -> int:
        return self.intrinsics.height

    @property
    def K(self) -> np.ndarray:
        return self.intrinsics.K

    @property
    def P(self) -> np.ndarray:
        """(3, 4) projection matrix (``[K | 0]`` unless one was given)."""
        if self.projection is None:
            return np.hstack([self.K, np.zeros((3, 1))])
        return np.asarray(self.projection, dtype=np.float64).reshape(3, 4)

    @property
    def R(self) -> np.ndarray:
        return np.asarray(self.rectification, dtype=np.float64).reshape(3, 3)

    def validate(self, max_size: int = MAX_IMAGE_SIZE) -> None:
        """Raise :class:`CalibrationError` on zero, negative or non-finite values, or a size
        over ``max_size``."""
        self.intrinsics.validate(max_size)
        Distortion.create(self.distortion.model, self.distortion.coeffs)
        if len(self.rectification) != 9 or (self.projection is not None
                                            and len(self.projection) != 12):
            raise CalibrationError(
                f'expected 9 values in R and 12 in P for camera {self.name!r}, got'
                f' {len(self.rectification)} and {len(self.projection or ())}'
            )
        if not np.all(np.isfinite(self.R)) or not np.all(np.isfinite(self.P)):
            raise CalibrationError(f'expected finite R and P matrices for camera {self.name!r}')

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same camera at another resolution; distortion is resolution-independent."""
        if (width, height) == (self.width, self.height):
            return self
        intr = self.intrinsics.scaled(width, height)
        proj = None
        if self.projection is not None:
            sx, sy = width / self.width, height / self.height
            p = self.P.copy()
            p[0, :] *= sx
            p[1, :] *= sy
            p[0, 2] += 0.5 * sx - 0.5
            p[1, 2] += 0.5 * sy - 0.5
            proj = tuple(float(v) for v in p.ravel())
        return replace(self, intrinsics=intr, projection=proj)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Project camera-frame points, distortion included.

        points: (..., 3) metres. Returns (..., 2) float64 pixels; NaN where Z <= 0.
        """
        p = np.asarray(points, dtype=np.float64)
        z = p[..., 2]
        with np.errstate(divide='ignore', invalid='ignore'):
            xy = p[..., :2] / np.where(z > 0, z, np.nan)[..., None]
        return self.normalized_to_pixels(distort_normalized(xy, self.distortion))

    def normalized_to_pixels(self, xy_d: np.ndarray) -> np.ndarray:
        """(..., 2) distorted normalised coordinates to (..., 2) pixels."""
        i = self.intrinsics
        u = i.fx * xy_d[..., 0] + i.cx
        v = i.fy * xy_d[..., 1] + i.cy
        return np.stack([u, v], axis=-1)

    def undistort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """(..., 2) pixels to (..., 2) undistorted normalised coordinates ``(X/Z, Y/Z)``."""
        px = np.asarray(pixels, dtype=np.float64)
        i = self.intrinsics
        xy_d = np.stack([(px[..., 0] - i.cx) / i.fx, (px[..., 1] - i.cy) / i.fy], axis=-1)
        return undistort_normalized(xy_d, self.distortion)

    def unproject(self, pixels: np.ndarray, depth: np.ndarray | float) -> np.ndarray:
        """Back-project pixels with their depth (Z, metres) to (..., 3) camera-frame points."""
        xy = self.undistort_pixels(pixels)
        z = np.asarray(depth, dtype=np.float64)
        z = np.broadcast_to(z, xy.shape[:-1])
        return np.stack([xy[..., 0] * z, xy[..., 1] * z, z], axis=-1)

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 2) float64 undistorted normalised coordinates of every pixel centre (cached)."""
        return _pixel_rays(self.intrinsics, self.distortion)


@functools.lru_cache(maxsize=16)
def _pixel_rays(intr: Intrinsics, dist: Distortion) -> np.ndarray:
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64),
                       np.arange(intr.height, dtype=np.float64))
    xy_d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy], axis=-1)
    rays = undistort_normalized(xy_d, dist)
    rays.setflags(write=False)
    return rays
