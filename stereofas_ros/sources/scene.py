"""The synthetic scene's geometry: the presentation's pose and head motion, the wall behind
it, and the presentation's surface ``Z = F(a, b)`` over the IR camera's undistorted
normalised coordinates ``(a, b) = (X/Z, Y/Z)``.

Surfaces are explicit functions of (a, b): the face relief on a head ellipsoid, a flat or
gently curled sheet for print and screen attacks, in front of a background plane (or the
wall alone, ``scene='plane'``). The IR images need no ray casting; the RGB renderer ray casts
against F by fixed-point iteration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from stereofas_ros.sources.face import (
    HEAD_DEPTH,
    TEX_HALF_H,
    TEX_HALF_W,
    TEX_RES,
    material_textures,
    sheet_extent,
)
from stereofas_ros.sources.materials import (
    BACKGROUND_NIR,
    BACKGROUND_RGB,
    MATERIALS,
    WALL_ALBEDO,
    Material,
)
from stereofas_ros.sources.synthetic_config import SceneKind, SyntheticConfig

# ------------------------------------------------------------------------------ the pose


@dataclass
class Pose:
    """Where the presentation is: its centre at IR normalised coordinates (a0, b0) and depth
    zc (m), rolled about the optical axis and turned about the vertical (yaw), in radians."""

    a0: float
    b0: float
    zc: float
    roll: float
    yaw: float


def head_pose(config: SyntheticConfig, t: float) -> Pose:
    """The head / sheet pose at time ``t`` (s): slight sway, nod, roll and yaw (none when
    ``config.motion`` is off or the scene is a wall)."""
    c = config
    if not c.motion or c.scene is SceneKind.PLANE:
        return Pose(0.0, 0.0, c.distance_m, 0.0, 0.0)
    w = 2.0 * math.pi
    return Pose(
        a0=0.012 * math.sin(w * 0.23 * t),
        b0=0.008 * math.sin(w * 0.17 * t + 1.0),
        zc=c.distance_m + 0.005 * math.sin(w * 0.11 * t + 2.0),
        roll=math.radians(2.0) * math.sin(w * 0.13 * t),
        yaw=math.radians(3.0) * math.sin(w * 0.19 * t + 0.5),
    )


# ------------------------------------------------------------------------------ the wall


@dataclass
class Background:
    """The static part of the scene as seen by one camera (computed once).

    z: IR-frame Z of what each pixel sees; s: Z in this camera's own frame; nir: 960 nm
    reflectance (x facing ratio); rgb: (H, W, 3) albedo, None for the IR camera. float32.
    """

    z: np.ndarray
    s: np.ndarray
    nir: np.ndarray
    rgb: np.ndarray | None


def wall_plane(config: SyntheticConfig) -> tuple[float, float]:
    """The static wall as (distance along the IR optical axis (m), tilt about the y axis)."""
    if config.scene is SceneKind.PLANE:
        return config.distance_m, 0.0
    return (config.background_m or config.distance_m + 0.6), math.radians(8.0)


def wall_nir(config: SyntheticConfig) -> float:
    """960 nm reflectance of the wall: white for scene='plane', grey behind a presentation."""
    return WALL_ALBEDO if config.scene is SceneKind.PLANE else BACKGROUND_NIR


def background_ir(config: SyntheticConfig, ir_a: np.ndarray) -> Background:
    """The wall seen along IR rays; ir_a: (H, W) float32 normalised x of each IR pixel."""
    dist, tilt = wall_plane(config)
    z = (dist / (math.cos(tilt) - math.sin(tilt) * ir_a)).astype(np.float32)
    nir = np.full(z.shape, wall_nir(config), np.float32)
    return Background(z, z, nir, None)


def background_rgb(config: SyntheticConfig, origin: list[float], dirs: list[np.ndarray]
                   ) -> Background:
    """The wall seen along RGB rays X(s) = origin + s * dir (IR frame, s = RGB-frame Z).

    origin: the RGB centre in the IR frame (3 floats); dirs: the three (Hc, Wc) float32
    components of each RGB pixel's ray in the IR frame (RGB-frame z = 1).
    """
    # Ray-plane intersection in closed form: n . (o + s d) = dist, n = (-sin, 0, cos).
    dist, tilt = wall_plane(config)
    n = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])
    o = np.asarray(origin)
    dx, _, dz = dirs
    s = ((dist - n @ o) / (n[0] * dx + n[2] * dz)).astype(np.float32)
    z = (o[2] + s * dz).astype(np.float32)
    nir = np.full(z.shape, wall_nir(config), np.float32)
    albedo = WALL_ALBEDO if config.scene is SceneKind.PLANE else BACKGROUND_RGB
    rgb = np.broadcast_to(np.asarray(albedo, np.float32), z.shape + (3,))
    return Background(z, s, nir, np.ascontiguousarray(rgb))


# ---------------------------------------------------------------------- the presentation


class Presentation:
    """The presentation's surface and appearance for one material (face-shaped or a sheet).

    Built from :func:`material_textures`; all coordinates are the IR camera's normalised
    ``(a, b)``.
    """

    def __init__(self, material: Material) -> None:
        self.material = material
        self.optics = MATERIALS[material]
        self.geometry, self.appearance_texture = material_textures(material)

    def surface_at(self, a: np.ndarray, b: np.ndarray, pose: Pose
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The presentation's surface at IR normalised coordinates ``(a, b) = (X/Z, Y/Z)``.

        Returns Z (m, float32) of the surface *extended past its outline* (the head's rim
        plane, or the sheet's plane: continuous, so ray casts converge), the mask of where the
        presentation really is, and texture coordinates (2, ...) for :meth:`appearance`.
        """
        cr, sr = math.cos(pose.roll), math.sin(pose.roll)
        xa = (a - np.float32(pose.a0)) * np.float32(pose.zc)
        ya = (b - np.float32(pose.b0)) * np.float32(pose.zc)
        xf = np.float32(cr) * xa + np.float32(sr) * ya
        yf = np.float32(cr) * ya - np.float32(sr) * xa
        mx = (xf + np.float32(TEX_HALF_W)) * np.float32(1.0 / TEX_RES)
        my = (yf + np.float32(TEX_HALF_H)) * np.float32(1.0 / TEX_RES)
        geom = cv2.remap(self.geometry, mx, my, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT)
        z = xf * np.float32(math.tan(pose.yaw)) + np.float32(pose.zc)
        if not self.optics.flat:
            z += np.float32(HEAD_DEPTH) - geom[..., 0]
        elif self.material is Material.PRINT:
            z += np.float32(0.4) * xf * xf  # a gently curled page
        return z, geom[..., 1] > 0.5, np.stack([mx, my])

    def surface(self, a: np.ndarray, b: np.ndarray, pose: Pose, z_bg: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The scene seen along IR rays: the nearer of presentation and background.

        z_bg: the background's Z at the same coordinates. Returns Z (m, float32), the mask of
        rays that see the presentation, and the texture coordinates.
        """
        z, inside, coords = self.surface_at(a, b, pose)
        mask = inside & (z < z_bg)
        return np.where(mask, z, z_bg), mask, coords

    def appearance(self, coords: np.ndarray, mask: np.ndarray, bg: np.ndarray | None,
                   bg_nir: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """RGB albedo (..., 3) (None if ``bg`` is None) and 960 nm reflectance x facing ratio
        at the texture coordinates, background values where ``mask`` is False."""
        app = cv2.remap(self.appearance_texture, coords[0], coords[1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT)
        nir = np.where(mask, app[..., 3], bg_nir)
        rgb = None if bg is None else np.where(mask[..., None], app[..., :3], bg)
        return rgb, nir

    def region(self, pose: Pose, a_grid: np.ndarray, b_grid: np.ndarray, margin: float
               ) -> tuple[slice, slice] | None:
        """Bounding box (rows, cols) of the pixels whose coordinates (a_grid, b_grid) can
        meet the presentation, widened by ``margin`` (normalised units); None when it is out
        of view."""
        hw, hh = sheet_extent(self.material)
        cr, sr = abs(math.cos(pose.roll)), abs(math.sin(pose.roll))
        ha = (cr * hw + sr * hh) / pose.zc + margin
        hb = (sr * hw + cr * hh) / pose.zc + margin
        inside = ((a_grid > pose.a0 - ha) & (a_grid < pose.a0 + ha)
                  & (b_grid > pose.b0 - hb) & (b_grid < pose.b0 + hb))
        rows = np.flatnonzero(inside.any(axis=1))
        cols = np.flatnonzero(inside.any(axis=0))
        if rows.size == 0 or cols.size == 0:
            return None
        return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)
