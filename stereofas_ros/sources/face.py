"""The synthetic face: a relief (forehead, brow ridge, eye sockets, nose, cheekbones, lips,
chin on a head ellipsoid) with skin albedo and facial features, as textures over face-local
metres, and the per-material textures of each presentation (a face-shaped mask or a sheet
that carries the face's picture)."""

from __future__ import annotations

import functools

import cv2
import numpy as np

from stereofas_ros.sources.materials import MATERIALS, Material

FACE_HALF_W = 0.075  # m, half width of the head ellipse
FACE_HALF_H = 0.105  # m, half height
HEAD_DEPTH = 0.07  # m, ellipsoid apex above its rim
TEX_RES = 0.0005  # m per texel of the face texture
TEX_HALF_W = 0.13
TEX_HALF_H = 0.16
# Half width and height (m) of the sheets of the print and replay attacks.
PRINT_SHEET_HALF = (0.105, 0.148)
SCREEN_HALF = (0.1, 0.135)


def _gauss(x: np.ndarray, y: np.ndarray, x0: float, y0: float, sx: float, sy: float
           ) -> np.ndarray:
    return np.exp(-(((x - x0) / sx) ** 2 + ((y - y0) / sy) ** 2) / 2.0)


@functools.lru_cache(maxsize=4)
def face_texture(smooth: bool = False) -> np.ndarray:
    """(Ht, Wt, 8) float32 texture over face-local metres (x right, y down, 0.5 mm texels).

    Channels: 0 relief h (m, toward the camera), 1 mask (1 inside the head), 2-4 skin albedo
    R, G, B, 5 darkness of facial features (brows, eyes, lips: 0..1), 6 shading n_z, 7 unused.
    ``smooth=True`` drops the fine relief (a cast mask).
    """
    nx = int(2 * TEX_HALF_W / TEX_RES) + 1
    ny = int(2 * TEX_HALF_H / TEX_RES) + 1
    x = np.linspace(-TEX_HALF_W, TEX_HALF_W, nx, dtype=np.float64)[None, :]
    y = np.linspace(-TEX_HALF_H, TEX_HALF_H, ny, dtype=np.float64)[:, None]
    e = 1.0 - (x / FACE_HALF_W) ** 2 - (y / FACE_HALF_H) ** 2
    mask = (e > 0).astype(np.float64)
    head = HEAD_DEPTH * np.sqrt(np.clip(e, 0.0, None))
    g = functools.partial(_gauss, x, y)
    relief = (
        0.006 * g(0.0, -0.06, 0.05, 0.02)  # forehead
        + 0.005 * (g(-0.03, -0.048, 0.02, 0.006) + g(0.03, -0.048, 0.02, 0.006))  # brow ridge
        - 0.013 * (g(-0.032, -0.03, 0.014, 0.009) + g(0.032, -0.03, 0.014, 0.009))  # sockets
        + 0.022 * g(0.0, 0.0, 0.008, 0.028) * (0.5 + 0.5 * np.tanh((y + 0.04) / 0.006))  # nose
        + 0.012 * g(0.0, 0.018, 0.011, 0.009)  # nose tip
        + 0.007 * (g(-0.045, 0.01, 0.015, 0.012) + g(0.045, 0.01, 0.015, 0.012))  # cheekbones
        + 0.004 * g(0.0, 0.058, 0.02, 0.006)  # lips
        + 0.005 * g(0.0, 0.092, 0.02, 0.012)  # chin
    )
    h = head + relief * mask
    if not smooth:
        rng = np.random.default_rng(12345)
        pores = cv2.GaussianBlur(rng.standard_normal((ny, nx)).astype(np.float32), (0, 0), 3)
        h = h + 0.0002 * pores * mask
    h = np.where(mask > 0, h, 0.0)
    features = np.clip(
        0.9 * (g(-0.03, -0.05, 0.017, 0.003) + g(0.03, -0.05, 0.017, 0.003))  # brows
        + 0.8 * (g(-0.032, -0.03, 0.009, 0.003) + g(0.032, -0.03, 0.009, 0.003))  # eyes
        + 0.3 * g(0.0, 0.058, 0.016, 0.004),  # lips
        0.0, 1.0,
    )
    skin = np.array([0.80, 0.58, 0.48])
    lips = np.array([0.65, 0.30, 0.30]) - skin
    dark = np.array([0.12, 0.09, 0.08]) - skin
    lip_w = g(0.0, 0.058, 0.016, 0.004)
    eye_brow = np.clip(features - 0.3 * lip_w, 0.0, 1.0)
    albedo = skin + lip_w[..., None] * lips + eye_brow[..., None] * dark
    albedo *= (1.0 + 0.05 * np.sin(x * 90.0) * np.sin(y * 70.0))[..., None]
    gy, gx = np.gradient(h, TEX_RES)
    nz = 1.0 / np.sqrt(1.0 + gx ** 2 + gy ** 2)
    tex = np.zeros((ny, nx, 8), np.float32)
    tex[..., 0] = h
    tex[..., 1] = mask
    tex[..., 2:5] = albedo * mask[..., None]
    tex[..., 5] = features * mask
    tex[..., 6] = np.where(mask > 0, nz, 1.0)
    tex.setflags(write=False)
    return tex


def material_textures(material: Material) -> tuple[np.ndarray, np.ndarray]:
    """Per-material lookup textures over face-local metres.

    Returns ``geometry`` (Ht, Wt, 2) float32: relief h (m) and presentation mask; and
    ``appearance`` (Ht, Wt, 4) float32: RGB albedo (with a screen's emission) and the 960 nm
    reflectance times the facing ratio. For sheets (print, replay) the mask is the sheet and h
    is 0; the picture on the sheet is the face's albedo, on a light backdrop.
    """
    o = MATERIALS[material]
    tex = face_texture(smooth=material in (Material.SILICONE_MASK, Material.RESIN_MASK))
    ny, nx = tex.shape[:2]
    inside = tex[..., 1] > 0.5
    geometry = np.zeros((ny, nx, 2), np.float32)
    appearance = np.zeros((ny, nx, 4), np.float32)
    nir = o.nir * (1.0 - o.nir_features * tex[..., 5])
    if o.flat:
        x = np.linspace(-TEX_HALF_W, TEX_HALF_W, nx)[None, :]
        y = np.linspace(-TEX_HALF_H, TEX_HALF_H, ny)[:, None]
        half_w, half_h = PRINT_SHEET_HALF if material is Material.PRINT else SCREEN_HALF
        sheet = (np.abs(x) < half_w) & (np.abs(y) < half_h)
        geometry[..., 1] = sheet
        backdrop = np.array([0.85, 0.85, 0.82], np.float32)
        pic = np.where(inside[..., None], tex[..., 2:5], backdrop)
        appearance[..., :3] = (pic * np.asarray(o.rgb_gain) + o.rgb_emission) * sheet[..., None]
        appearance[..., 3] = np.where(sheet, nir, 0.0)
    else:
        geometry[..., 0] = tex[..., 0]
        geometry[..., 1] = tex[..., 1]
        appearance[..., :3] = tex[..., 2:5] * np.asarray(o.rgb_gain)
        appearance[..., 3] = nir * tex[..., 6] * tex[..., 1]
    return geometry, appearance


def sheet_extent(material: Material) -> tuple[float, float]:
    """Half width and height (m) of the presentation in face-local coordinates."""
    if material is Material.PRINT:
        return PRINT_SHEET_HALF
    if material is Material.REPLAY:
        return SCREEN_HALF
    return FACE_HALF_W, FACE_HALF_H
