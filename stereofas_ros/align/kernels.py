"""The per-pixel loops of D2C, compiled by numba: projecting depth pixels into the RGB image
(:func:`project`), the z-buffer of the direct hits (:func:`zbuffer`) and the footprints that
fill upsampling holes (:func:`splat_footprints`).

Why compiled loops: the z-buffer is a scatter with a minimum (``np.minimum.at``, which numpy
runs element by element under the interpreter lock), and the projection in numpy is ~45
array passes over temporaries; one loop over the pixels does each in a fraction of the time
(640x400: the direct pass 3.3 -> 1.0 ms) and releases the GIL (``nogil``). The arithmetic is
numpy's, operation for operation in float32 (no fast-math, no fused multiply-add), so the
aligned images are bit for bit those of the vectorised numpy passes this replaced. Compiled
on first use and cached beside this file (``cache=True``; numba falls back to a user cache
where the package folder is read-only).

Lens constants (:func:`lens_constants`): the RGB projection with the focal lengths folded
into the distortion polynomial, ``u = x m + fx p2 r2 + cx``, ``v = sy (y m + fx p1 r2) + cy``,
``m = fx (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3) + 2 fx (p1 y +
p2 x)``; zero terms are exact no-ops for finite coordinates.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from stereofas_ros.camera import CameraModel, DistortionModel

# lens constants, float32: Horner numerator (fx k3, fx k2, fx k1) and denominator (k6, k5,
# k4), fx, sy = fy / fx, cx, cy, 2 fx p1, 2 fx p2, fx p1, fx p2, rational (1.0 / 0.0)
INT32_MIN = -2147483648


def lens_constants(rgb: CameraModel, ox: float, oy: float) -> np.ndarray:
    """The float32 constants of :func:`project` for the RGB camera, ``ox``, ``oy`` added to
    the pixel coordinates (the canvas padding, +0.5 so that truncation rounds)."""
    i, d = rgb.intrinsics, rgb.distortion
    c = d.coeffs
    fx = i.fx
    rational = d.model is DistortionModel.RATIONAL_POLYNOMIAL
    p1, p2 = c[2], c[3]
    values = [fx * c[4], fx * c[1], fx * c[0],
              *((c[7], c[6], c[5]) if rational else (0.0, 0.0, 0.0)),
              fx, i.fy / fx, i.cx + ox, i.cy + oy,
              2.0 * fx * p1, 2.0 * fx * p2, fx * p1, fx * p2, 1.0 if rational else 0.0]
    return np.array(values, np.float32)


@njit(cache=True, nogil=True, error_model='numpy')
def project(d: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray, tx: np.float32,
            ty: np.float32, tz: np.float32, lens: np.ndarray, clamp: bool, umax: np.float32,
            vmax: np.float32, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> None:
    """Depth ``d`` (mm, any real dtype; 0 = invalid: NaN coordinates) along rays (a, b, c)
    moved by (tx, ty, tz) mm -> RGB pixel coordinates ``u``, ``v`` and ``z`` = Z in the RGB
    frame + 0.5 (mm). ``clamp``: u, v into [0, umax] x [0, vmax], NaN to 0 (the canvas)."""
    one, zero, half = np.float32(1.0), np.float32(0.0), np.float32(0.5)
    n0, n1, n2, e0, e1, e2 = lens[0], lens[1], lens[2], lens[3], lens[4], lens[5]
    fx, sy, cx, cy = lens[6], lens[7], lens[8], lens[9]
    t1, t2, s1, s2 = lens[10], lens[11], lens[12], lens[13]
    rational = lens[14] != zero
    for i in range(d.size):
        dd = np.float32(d[i])
        w = one / dd
        den = w * tz
        den = den + c[i]
        x = w * tx
        x = x + a[i]
        y = w * ty
        y = y + b[i]
        w = one / den
        x = x * w
        y = y * w
        r2 = x * x
        r2 = r2 + y * y
        m = r2 * n0
        m = (m + n1) * r2
        m = (m + n2) * r2
        m = m + fx
        if rational:
            q = r2 * e0
            q = (q + e1) * r2
            q = (q + e2) * r2
            m = m / (q + one)
        m = m + y * t1
        m = m + x * t2
        uu = x * m
        uu = uu + r2 * s2
        vv = y * m
        vv = vv + r2 * s1
        uu = uu + cx
        vv = vv * sy
        vv = vv + cy
        if clamp:
            uu = uu if uu > zero else zero
            uu = uu if uu < umax else umax
            vv = vv if vv > zero else zero
            vv = vv if vv < vmax else vmax
        u[i] = uu
        v[i] = vv
        zz = den * dd
        z[i] = zz + half


@njit(cache=True, nogil=True)
def zbuffer(u: np.ndarray, v: np.ndarray, z: np.ndarray, wp: int, canvas: np.ndarray,
            key: np.ndarray, pidx: np.ndarray) -> None:
    """The direct hits into the flat int64 ``canvas`` (row length ``wp``): per pixel i its
    cell ``pidx[i]`` (from clamped u, v, truncated) and ``key[i]`` = (trunc(z) << 32) | i,
    the smallest key winning a cell (the nearest point; NaN z, an invalid depth on the
    cropped ring, keys as numpy's cast gives it: INT32_MIN)."""
    for i in range(u.size):
        p = np.int64(np.int32(v[i])) * wp + np.int64(np.int32(u[i]))
        pidx[i] = p
        zz = z[i]
        if zz > -2147483648.0 and zz < 2147483647.0:
            hi = np.int64(np.int32(zz))
        else:
            hi = np.int64(INT32_MIN)
        k = (hi << 32) | np.int64(i)
        key[i] = k
        if k < canvas[p]:
            canvas[p] = k


@njit(cache=True, nogil=True, inline='always')
def _fmin(a: np.float32, b: np.float32) -> np.float32:
    return a if (a <= b or b != b) else b  # NaN-ignoring, as np.fmin


@njit(cache=True, nogil=True, inline='always')
def _fmax(a: np.float32, b: np.float32) -> np.float32:
    return a if (a >= b or b != b) else b  # NaN-ignoring, as np.fmax


@njit(cache=True, nogil=True, inline='always')
def _span(centre: np.float32, a: np.float32, b: np.float32, lo: np.float32, hi: np.float32,
          top: np.float32, span: np.float32) -> tuple[np.float32, np.float32]:
    """First cell and cell count of a footprint along one axis (NaN: none); the centres
    are + 0.5, lo = 0.5 + margin, hi = margin - 0.5."""
    first = _fmin(a, b)
    first = first + centre
    first = first - lo
    first = np.float32(np.ceil(first))
    end = _fmax(a, b)
    end = end + centre
    end = end + hi
    end = np.float32(np.ceil(end))
    end = end - first
    if first == first:  # np.clip keeps NaN
        first = min(max(first, np.float32(0.0)), top)
    if end == end:
        end = min(max(end, np.float32(0.0)), span)
    return first, end


@njit(cache=True, nogil=True)
def splat_footprints(idx: np.ndarray, table: np.ndarray, d: np.ndarray, u: np.ndarray,
                     v: np.ndarray, key: np.ndarray, pidx: np.ndarray, near: np.ndarray,
                     targets: np.ndarray, canvas: np.ndarray, reach: int, wp: int, hp: int,
                     lo: np.float32, hi: np.float32) -> None:
    """Z-buffer the footprints of the depth pixels ``idx`` whose direct hit is ``near`` a
    hole into the ``canvas`` cells that are ``targets`` (see holes.Footprints.fill):
    ``table`` (8, F) the corner offsets at 1 / z = 0 and their slopes in 1 / z; the
    rectangles grown by a margin: lo = 0.5 + margin, hi = margin - 0.5 (float32)."""
    span = np.float32(2 * reach + 1)
    top_x, top_y = np.float32(wp - 2 * reach - 2), np.float32(hp - 2 * reach - 2)
    for j in range(idx.size):
        i = idx[j]
        if not near[pidx[i]]:
            continue
        w = np.float32(1.0) / np.float32(d[i])
        o0 = table[0, j] + table[4, j] * w
        o1 = table[1, j] + table[5, j] * w
        o2 = table[2, j] + table[6, j] * w
        o3 = table[3, j] + table[7, j] * w
        x0, nx = _span(u[i], o0, o2, lo, hi, top_x, span)
        y0, ny = _span(v[i], o1, o3, lo, hi, top_y, span)
        if not (nx > 0 and ny > 0):  # also NaN
            continue
        base = np.int64(y0) * wp + np.int64(x0)
        k = key[i]
        for oy in range(np.int64(ny)):
            row = base + oy * wp
            for ox in range(np.int64(nx)):
                t = row + ox
                if targets[t] and k < canvas[t]:
                    canvas[t] = k
