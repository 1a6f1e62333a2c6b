"""The embedded synthetic camera: a structured-light RGB + IR module that needs no hardware.

It stands in for the paper's Orbbec module and renders, deterministically from a seed and a
frame index:

- ``rgb``: (H, W, 3) uint8 through the RGB camera model *with its distortion* (ray cast);
- ``ir``: the 960 nm flood image in the IR camera (projector off);
- ``speckle``: the IR image with the laser dot pattern (projector on);
- ``depth_ir``: ground-truth depth (Z, metres, float32; 0 = nothing) in the IR frame, and
  ``disparity``: the ground-truth speckle disparity in pixels;
- ``depth_rgb``: ground-truth depth (Z in the RGB frame) per RGB pixel, for checking D2C;
- the reference speckle image at z0 (:meth:`SyntheticCamera.reference_image`).

Speckle model. The projector sits at ``b`` along the IR camera's +x axis and shares its
intrinsics (a rectified projector). A dot that lies at column ``u_ref`` in the reference image
(a wall at z0) appears at ``u = u_ref + d`` on a surface at depth z, with
``d = f * b * (1/z - 1/z0)``. The speckle image is therefore rendered, per pixel, as the
reference pattern sampled at ``(u - d(u, v), v)`` (bicubic) times the surface's 960 nm
reflectance and fall-off. This is the DESIGN.md relation exactly: warping the reference by the
ground-truth disparity reproduces the pattern of the speckle image.

Geometry. Surfaces are explicit functions ``Z = F(a, b)`` of the IR camera's undistorted
normalised coordinates ``(a, b) = (X/Z, Y/Z)``: a face relief (forehead, brow ridge, eye
sockets, nose, cheekbones, lips, chin on a head ellipsoid) in front of a background plane, or a
flat / gently curled sheet for print and screen attacks, or a wall (``scene='plane'``). The IR
images need no ray casting; RGB pixels are ray cast against F by fixed-point iteration.

Materials (960 nm values are reflectance relative to a white wall; rationale in MATERIALS):
live skin, paper print, screen replay, silicone mask, resin mask.
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.camera import Rig
from stereofas_ros.errors import ConfigError

PATTERN_DIR = Path(__file__).resolve().parents[1] / 'data' / 'patterns'
FACE_HALF_W = 0.075  # m, half width of the head ellipse
FACE_HALF_H = 0.105  # m, half height
HEAD_DEPTH = 0.07  # m, ellipsoid apex above its rim
TEX_RES = 0.0005  # m per texel of the face texture
TEX_HALF_W = 0.13
TEX_HALF_H = 0.16


class Material(enum.Enum):
    """Presentation (bona fide or attack instrument) in front of the camera."""

    LIVE = 'live'
    PRINT = 'print'
    REPLAY = 'replay'
    SILICONE_MASK = 'silicone_mask'
    RESIN_MASK = 'resin_mask'


class SceneKind(enum.Enum):
    FACE = 'face'
    PLANE = 'plane'
    BOARD = 'board'


@dataclass(frozen=True)
class MaterialOptics:
    """How a presentation looks in RGB and at 960 nm.

    rgb_gain: multiplies the face's skin albedo texture per channel. rgb_emission: light the
    surface emits itself (a screen), added in RGB only. nir: 960 nm reflectance of the base
    material. nir_features: how strongly dark facial features (brows, lashes, pupils) show at
    960 nm (melanin and carbon-black ink absorb there; colour dyes and screens do not).
    speckle_blur_px: sub-surface scattering spreads each laser dot (skin, silicone) and lowers
    the speckle contrast; hard surfaces keep sharp dots. flat: the instrument is a sheet.
    """

    rgb_gain: tuple[float, float, float]
    rgb_emission: float
    nir: float
    nir_features: float
    speckle_blur_px: float
    flat: bool
    rationale: str


MATERIALS: dict[Material, MaterialOptics] = {
    Material.LIVE: MaterialOptics(
        (1.0, 1.0, 1.0), 0.0, 0.55, 0.35, 0.9, False,
        'Skin reflects about 50-60 % at 960 nm (less than at 850 nm: water absorbs near'
        ' 970 nm); melanin in brows and lashes still absorbs; the dermis scatters light under'
        ' the surface, which blurs laser dots and lowers speckle contrast.',
    ),
    Material.PRINT: MaterialOptics(
        (0.92, 0.9, 0.88), 0.0, 0.80, 0.6, 0.2, True,
        'Office paper is bright at 960 nm (~80 %). Colour inks are nearly transparent there,'
        ' but the black (carbon) component of dark features absorbs, so they stay dark in IR'
        ' while skin tones vanish; the sheet is flat or gently curled; dots stay sharp.',
    ),
    Material.REPLAY: MaterialOptics(
        (0.75, 0.75, 0.8), 0.35, 0.12, 0.0, 0.0, True,
        'A phone or tablet screen emits visible light only (bright in RGB) and its glass,'
        ' polariser and black matrix reflect little at 960 nm (dark in IR, no facial'
        ' features there); the screen is flat and specular, so dots are sharp but dim.',
    ),
    Material.SILICONE_MASK: MaterialOptics(
        (0.97, 0.93, 0.92), 0.0, 0.68, 0.15, 0.6, False,
        'Pigmented silicone is a little brighter than skin at 960 nm and translucent, so it'
        ' also blurs dots (less than skin); painted features are weak in IR; face-shaped.',
    ),
    Material.RESIN_MASK: MaterialOptics(
        (0.95, 0.9, 0.85), 0.0, 0.38, 0.1, 0.0, False,
        'Painted hard resin reflects less at 960 nm than skin and has no sub-surface'
        ' scattering: sharp, high-contrast dots on a face-shaped but rigid surface.',
    ),
}


@dataclass(frozen=True)
class SyntheticConfig:
    """What the synthetic camera shows. Distances in metres.

    distance_m: depth of the face (the head ellipsoid's apex, between the cheeks) or of the
    sheet / wall. background_m: depth of the background plane (0: distance + 0.6 m).
    pattern: 'astra' (a real Orbbec IR dot pattern, shipped), 'random' (generated dots) or a
    path to a PNG. motion: slight head motion over time.
    """

    material: Material = Material.LIVE
    scene: SceneKind = SceneKind.FACE
    distance_m: float = 0.5
    background_m: float = 0.0
    seed: int = 0
    fps: float = 30.0
    motion: bool = True
    pattern: str = 'astra'
    noise_dn: float = 1.0
    ir_gain: float = 200.0
    ambient_dn: float = 6.0
    # scene='board': a calibration board at varying poses (a new pose every frame, cycling
    # through board_poses of them), rendered through both cameras with their distortion.
    board: str = 'circles'
    board_cols: int = 7
    board_rows: int = 6
    board_spacing_m: float = 0.03
    board_ring: bool = True
    board_poses: int = 40

    def validate(self) -> None:
        if not (0.15 <= self.distance_m <= 5.0):
            raise ConfigError(f'expected distance_m in [0.15, 5.0], got {self.distance_m}')
        if self.background_m and self.background_m <= self.distance_m + 0.1:
            raise ConfigError(
                f'expected background_m > distance_m + 0.1 m, got {self.background_m}'
            )
        if not (0.0 < self.fps <= 1000.0):
            raise ConfigError(f'expected fps in (0, 1000], got {self.fps}')
        if not (0.0 <= self.noise_dn <= 50.0):
            raise ConfigError(f'expected noise_dn in [0, 50], got {self.noise_dn}')
        if self.board_poses < 3:
            raise ConfigError(f'expected board_poses >= 3, got {self.board_poses}')


@dataclass
class SyntheticFrame:
    """One capture. Images share the capture instant ``time_s`` (index / fps)."""

    index: int
    time_s: float
    rgb: np.ndarray  # (Hc, Wc, 3) uint8
    ir: np.ndarray  # (H, W) uint8, 960 nm flood
    speckle: np.ndarray  # (H, W) uint8, laser on
    depth_ir: np.ndarray  # (H, W) float32 metres, 0 = no surface
    disparity: np.ndarray  # (H, W) float32 pixels, ground truth
    depth_rgb: np.ndarray  # (Hc, Wc) float32 metres (Z in the RGB frame)
    ir_in_rgb: np.ndarray  # (Hc, Wc) uint8, the flood IR rendered in the RGB frame
    face_mask: np.ndarray  # (H, W) bool, presentation pixels (face / sheet)
    face_mask_rgb: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, bool))

    @property
    def depth_ir_mm(self) -> np.ndarray:
        """(H, W) uint16 millimetres, 0 = invalid (REP 118)."""
        return depth_to_mm(self.depth_ir)

    @property
    def depth_rgb_mm(self) -> np.ndarray:
        return depth_to_mm(self.depth_rgb)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """float metres (0 / NaN = invalid) to uint16 millimetres (0 = invalid, saturating)."""
    d = np.nan_to_num(depth_m, nan=0.0) * 1000.0
    return np.clip(np.rint(d), 0, 65535).astype(np.uint16)


# ------------------------------------------------------------------------------- patterns

def load_pattern(name: str, width: int, height: int, seed: int = 0) -> np.ndarray:
    """The projector's dot pattern at the IR resolution, float32 in [0, ~1] (dots ~1).

    'astra': the shipped real Orbbec Astra pattern (central 1280x800 window, area-resampled);
    'random': a generated pattern; anything else is a path to an image file.
    """
    if name == 'random':
        return _random_pattern(width, height, seed)
    path = PATTERN_DIR / 'astra' / 'astra_infinity.png' if name == 'astra' else Path(name)
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ConfigError(f'expected a readable pattern image, got {path}')
    if img.ndim == 3:
        img = img[..., 0]
    img = img.astype(np.float32)
    h0, w0 = img.shape
    aspect = width / height
    # Crop the largest centred window of the target aspect, then resample.
    cw, ch = (w0, round(w0 / aspect)) if w0 / h0 < aspect else (round(h0 * aspect), h0)
    cw, ch = min(cw, w0), min(ch, h0)
    x0, y0 = (w0 - cw) // 2, (h0 - ch) // 2
    img = img[y0:y0 + ch, x0:x0 + cw]
    interp = cv2.INTER_AREA if cw >= width else cv2.INTER_CUBIC
    img = cv2.resize(img, (width, height), interpolation=interp)
    img -= float(np.percentile(img, 1))
    img /= max(float(np.percentile(img, 99.5)), 1e-6)
    return np.clip(img, 0.0, 1.5).astype(np.float32)


def _random_pattern(width: int, height: int, seed: int) -> np.ndarray:
    """Random Gaussian dots (~0.08 per pixel), a brighter zero-order spot, vignetting."""
    rng = np.random.default_rng([seed, 7919])
    up = 4
    canvas = np.zeros((height * up, width * up), np.float32)
    n = int(0.08 * width * height)
    xs = rng.integers(0, width * up, n)
    ys = rng.integers(0, height * up, n)
    canvas[ys, xs] = rng.uniform(0.5, 1.0, n).astype(np.float32)
    canvas = cv2.GaussianBlur(canvas, (0, 0), 0.7 * up)
    img = cv2.resize(canvas, (width, height), interpolation=cv2.INTER_AREA)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((xx - width / 2) / width) ** 2 + ((yy - height / 2) / height) ** 2
    img *= (1.0 - 0.6 * r2) * (1.0 + 0.8 * np.exp(-r2 / 0.002))
    return (img / max(float(np.percentile(img, 99.5)), 1e-6)).astype(np.float32)


# ---------------------------------------------------------------------------- face texture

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


# ------------------------------------------------------------------------------- renderer

@dataclass
class _Pose:
    a0: float
    b0: float
    zc: float
    roll: float
    yaw: float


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
        half_w, half_h = (0.105, 0.148) if material is Material.PRINT else (0.1, 0.135)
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


BACKGROUND_RGB = np.array([0.35, 0.38, 0.42], np.float32)
BACKGROUND_NIR = 0.45
WALL_ALBEDO = 0.8
SPECKLE_GAIN = 1.6  # laser dots relative to the flood exposure


def _sheet_extent(material: Material) -> tuple[float, float]:
    """Half width and height (m) of the presentation in face-local coordinates."""
    if material is Material.PRINT:
        return 0.105, 0.148
    if material is Material.REPLAY:
        return 0.1, 0.135
    return FACE_HALF_W, FACE_HALF_H


class _Background:
    """The static part of the scene as seen by one camera (computed once)."""

    def __init__(self, z: np.ndarray, s: np.ndarray, nir: np.ndarray, rgb: np.ndarray | None):
        self.z = z  # IR-frame Z of what each pixel sees
        self.s = s  # Z in this camera's own frame
        self.nir = nir  # 960 nm reflectance (x facing ratio)
        self.rgb = rgb


class SyntheticCamera:
    """Renders frames for a :class:`Rig` (at its stream resolutions) and a config.

    The background (a tilted wall, or the wall of ``scene='plane'``) is static and rendered
    once; per frame only the region that the presentation can cover is evaluated.
    """

    def __init__(self, rig: Rig, config: SyntheticConfig | None = None) -> None:
        self.config = c = config or SyntheticConfig()
        c.validate()
        for check in (rig.projector.validate, rig.ir.validate, rig.rgb.validate,
                      rig.T_rgb_from_ir.validate):
            check()
        self.rig = rig
        self.optics = MATERIALS[c.material]
        ir, rgb = rig.ir, rig.rgb
        rays = ir.pixel_rays()
        self._ir_a = np.ascontiguousarray(rays[..., 0], dtype=np.float32)
        self._ir_b = np.ascontiguousarray(rays[..., 1], dtype=np.float32)
        rays = rgb.pixel_rays()
        ext = rig.T_rgb_from_ir
        r = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], axis=-1)
        d = r @ ext.R  # rows are R^T r: RGB pixel rays expressed in the IR frame
        self._rgb_dir = [np.ascontiguousarray(d[..., i], dtype=np.float32) for i in range(3)]
        self._rgb_origin = [float(v) for v in -(ext.R.T @ ext.t)]
        # Where each RGB ray points, in IR normalised coordinates (at infinite distance).
        self._rgb_a = self._rgb_dir[0] / self._rgb_dir[2]
        self._rgb_b = self._rgb_dir[1] / self._rgb_dir[2]
        self._geom, self._app = material_textures(c.material)
        self._pattern = load_pattern(c.pattern, ir.width, ir.height, c.seed)
        blur = self.optics.speckle_blur_px
        self._pattern_mat = (cv2.GaussianBlur(self._pattern, (0, 0), blur) if blur > 0
                             else self._pattern)
        rng = np.random.default_rng([c.seed, 1])
        self._pad = 64
        self._noise_ir = rng.standard_normal(
            (ir.height + self._pad, ir.width + self._pad)).astype(np.float32)
        self._noise_rgb = rng.standard_normal(
            (rgb.height + self._pad, rgb.width + self._pad, 3)).astype(np.float32)
        self._fb = ir.intrinsics.fx * rig.projector.baseline_m
        self._cols = np.arange(ir.width, dtype=np.float32)[None, :]
        self._rows = np.broadcast_to(np.arange(ir.height, dtype=np.float32)[:, None],
                                     (ir.height, ir.width)).copy()
        self._bg_ir = self._background_ir()
        self._bg_rgb = self._background_rgb()
        self._bg_speckle_pat = self._speckle_pattern(self._bg_ir.z)
        self._board_scene = _BoardScene(self) if c.scene is SceneKind.BOARD else None

    # -- geometry -------------------------------------------------------------------------

    @property
    def fb(self) -> float:
        """f * b in pixel-metres (IR fx times the projector baseline)."""
        return self._fb

    def pose(self, index: int) -> _Pose:
        """Head / sheet pose at frame ``index``: slight sway, nod, roll and yaw."""
        c = self.config
        t = index / c.fps
        if not c.motion or c.scene is SceneKind.PLANE:
            return _Pose(0.0, 0.0, c.distance_m, 0.0, 0.0)
        w = 2.0 * math.pi
        return _Pose(
            a0=0.012 * math.sin(w * 0.23 * t),
            b0=0.008 * math.sin(w * 0.17 * t + 1.0),
            zc=c.distance_m + 0.005 * math.sin(w * 0.11 * t + 2.0),
            roll=math.radians(2.0) * math.sin(w * 0.13 * t),
            yaw=math.radians(3.0) * math.sin(w * 0.19 * t + 0.5),
        )

    def _wall(self) -> tuple[float, float]:
        """The static wall as (distance along the optical axis, tilt about the y axis)."""
        c = self.config
        if c.scene is SceneKind.PLANE:
            return c.distance_m, 0.0
        return (c.background_m or c.distance_m + 0.6), math.radians(8.0)

    def _background_ir(self) -> _Background:
        dist, tilt = self._wall()
        z = (dist / (math.cos(tilt) - math.sin(tilt) * self._ir_a)).astype(np.float32)
        nir = np.full(z.shape, self._wall_nir(), np.float32)
        return _Background(z, z, nir, None)

    def _background_rgb(self) -> _Background:
        # Ray-plane intersection in closed form: n . (o + s d) = dist, n = (-sin, 0, cos).
        dist, tilt = self._wall()
        n = np.array([-math.sin(tilt), 0.0, math.cos(tilt)])
        o = np.asarray(self._rgb_origin)
        dx, _, dz = self._rgb_dir
        s = ((dist - n @ o) / (n[0] * dx + n[2] * dz)).astype(np.float32)
        z = (o[2] + s * dz).astype(np.float32)
        nir = np.full(z.shape, self._wall_nir(), np.float32)
        albedo = WALL_ALBEDO if self.config.scene is SceneKind.PLANE else BACKGROUND_RGB
        rgb = np.broadcast_to(np.asarray(albedo, np.float32), z.shape + (3,))
        return _Background(z, s, nir, np.ascontiguousarray(rgb))

    def _wall_nir(self) -> float:
        return WALL_ALBEDO if self.config.scene is SceneKind.PLANE else BACKGROUND_NIR

    def presentation(self, a: np.ndarray, b: np.ndarray, pose: _Pose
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
        geom = cv2.remap(self._geom, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        z = xf * np.float32(math.tan(pose.yaw)) + np.float32(pose.zc)
        if not self.optics.flat:
            z += np.float32(HEAD_DEPTH) - geom[..., 0]
        elif self.config.material is Material.PRINT:
            z += np.float32(0.4) * xf * xf  # a gently curled page
        return z, geom[..., 1] > 0.5, np.stack([mx, my])

    def surface(self, a: np.ndarray, b: np.ndarray, pose: _Pose, z_bg: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The scene seen along IR rays: the nearer of presentation and background.

        z_bg: the background's Z at the same coordinates. Returns Z (m, float32), the mask of
        rays that see the presentation, and the texture coordinates.
        """
        z, inside, coords = self.presentation(a, b, pose)
        mask = inside & (z < z_bg)
        return np.where(mask, z, z_bg), mask, coords

    def appearance(self, coords: np.ndarray, mask: np.ndarray, bg: np.ndarray | None,
                   bg_nir: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """RGB albedo (..., 3) (None if ``bg`` is None) and 960 nm reflectance x facing ratio
        at the texture coordinates, background values where ``mask`` is False."""
        app = cv2.remap(self._app, coords[0], coords[1], cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT)
        nir = np.where(mask, app[..., 3], bg_nir)
        rgb = None if bg is None else np.where(mask[..., None], app[..., :3], bg)
        return rgb, nir

    def _region(self, pose: _Pose, a_grid: np.ndarray, b_grid: np.ndarray, margin: float
                ) -> tuple[slice, slice] | None:
        """Bounding box (rows, cols) of the pixels whose coordinates can meet the
        presentation; None when it is out of view or the scene has none."""
        if self.config.scene is SceneKind.PLANE:
            return None
        hw, hh = _sheet_extent(self.config.material)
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

    def _speckle_pattern(self, z: np.ndarray, rows: slice = slice(None),
                         cols: slice = slice(None), mask: np.ndarray | None = None
                         ) -> np.ndarray:
        """The reference pattern displaced by d = fb (1/z - 1/z0), for pixels [rows, cols]:
        sharp dots on the wall, the material's (sub-surface blurred) dots where ``mask``."""
        mx = self._cols[:, cols] - self.disparity(z)
        my = self._rows[rows, cols]
        sharp = cv2.remap(self._pattern, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        if mask is None or self._pattern_mat is self._pattern:
            return sharp
        blurred = cv2.remap(self._pattern_mat, mx, my, cv2.INTER_CUBIC,
                            borderMode=cv2.BORDER_REFLECT)
        return np.where(mask, blurred, sharp)

    def disparity(self, z: np.ndarray) -> np.ndarray:
        """Speckle disparity (px, float32) of IR pixels at depth z: fb (1/z - 1/z0)."""
        return np.float32(self._fb) / z - np.float32(self._fb / self.rig.projector.z0_m)

    def _noise(self, base: np.ndarray, rng: np.random.Generator, shape: tuple[int, ...]
               ) -> np.ndarray:
        oy, ox = rng.integers(0, self._pad, 2)
        return base[oy:oy + shape[0], ox:ox + shape[1]]

    # -- images ---------------------------------------------------------------------------

    def render(self, index: int) -> SyntheticFrame:
        """Render capture ``index`` (deterministic in seed and index)."""
        if self._board_scene is not None:
            return self._board_scene.render(index)
        c = self.config
        pose = self.pose(index)
        rng = np.random.default_rng([c.seed, index])
        bg = self._bg_ir
        z, nir = bg.z.copy(), bg.nir.copy()
        mask = np.zeros(z.shape, bool)
        pat = self._bg_speckle_pat.copy()
        region = self._region(pose, self._ir_a, self._ir_b, 2.0 / self.rig.ir.intrinsics.fx)
        if region is not None:
            rs, cs = region
            zr, mr, coords = self.surface(self._ir_a[rs, cs], self._ir_b[rs, cs], pose,
                                          bg.z[rs, cs])
            z[rs, cs], mask[rs, cs] = zr, mr
            nir[rs, cs] = self.appearance(coords, mr, None, bg.nir[rs, cs])[1]
            pat[rs, cs] = self._speckle_pattern(zr, rs, cs, mr)
        dist2 = np.float32(c.distance_m ** 2)
        refl = nir * (dist2 / (z * z))  # reflectance x fall-off (exposure set for distance_m)
        gain = np.float32(c.ir_gain)
        ir = gain * refl + np.float32(c.ambient_dn)
        ir += np.float32(c.noise_dn) * self._noise(self._noise_ir, rng, z.shape)
        speckle = (np.float32(SPECKLE_GAIN) * gain) * refl * pat + np.float32(0.3 * c.ambient_dn)
        speckle += np.float32(c.noise_dn) * self._noise(self._noise_ir, rng, z.shape)
        # A sheet is a plane: two steps converge to 1e-7 m; the face's relief needs four.
        s_c, z_c, mask_c, rgb_alb, nir_c = self._render_rgb(
            pose, iterations=2 if self.optics.flat else 4)
        rgb = rgb_alb * np.float32(0.85 * 255.0)
        rgb += np.float32(1.5 * c.noise_dn) * self._noise(self._noise_rgb, rng, rgb.shape)
        ir_c = gain * nir_c * (dist2 / (z_c * z_c)) + np.float32(c.ambient_dn)
        return SyntheticFrame(
            index=index,
            time_s=index / c.fps,
            rgb=_to_u8(rgb),
            ir=_to_u8(ir),
            speckle=_to_u8(speckle),
            depth_ir=z,
            disparity=self.disparity(z),
            depth_rgb=s_c,
            ir_in_rgb=_to_u8(ir_c),
            face_mask=mask,
            face_mask_rgb=mask_c,
        )

    def _render_rgb(self, pose: _Pose, iterations: int = 4):
        """Ray cast the RGB pixels that can see the presentation; the rest see the wall.

        A ray is X(s) = o + s * dir in the IR frame, s being the point's Z in the RGB frame.
        Fixed-point iteration s <- (F(a, b) - o_z) / d_z converges in a few steps (the rays
        differ from IR rays only by the ~1 cm baseline). Returns s, IR-frame Z, mask, RGB
        albedo and 960 nm reflectance.
        """
        bg = self._bg_rgb
        s, z, nir = bg.s.copy(), bg.z.copy(), bg.nir.copy()
        rgb = bg.rgb.copy()
        mask = np.zeros(s.shape, bool)
        ox, oy, oz = self._rgb_origin
        parallax = 2.0 * math.sqrt(ox * ox + oy * oy + oz * oz) / max(pose.zc - 0.15, 0.05)
        region = self._region(pose, self._rgb_a, self._rgb_b,
                              parallax + 2.0 / self.rig.rgb.intrinsics.fx)
        if region is None:
            return s, z, mask, rgb, nir
        rs, cs = region
        dx, dy, dz = (d[rs, cs] for d in self._rgb_dir)
        sr = np.full(dx.shape, pose.zc, np.float32)
        for _ in range(iterations):
            inv = np.float32(1.0) / (dz * sr + np.float32(oz))
            zr, inside, coords = self.presentation((dx * sr + np.float32(ox)) * inv,
                                                   (dy * sr + np.float32(oy)) * inv, pose)
            sr = (zr - np.float32(oz)) / dz
        # Along one ray, the nearer surface in the RGB frame is the one seen.
        mr = inside & (sr < bg.s[rs, cs])
        s[rs, cs] = np.where(mr, sr, bg.s[rs, cs])
        z[rs, cs] = np.where(mr, zr, bg.z[rs, cs])
        mask[rs, cs] = mr
        rgb_r, nir_r = self.appearance(coords, mr, bg.rgb[rs, cs], bg.nir[rs, cs])
        rgb[rs, cs], nir[rs, cs] = rgb_r, nir_r
        return s, z, mask, rgb, nir

    def reference_image(self) -> np.ndarray:
        """(H, W) uint16: the speckle image of a white wall at z0, noise-free (as if averaged
        over many frames). Units: the 8-bit stream's DN x 128 (no saturation)."""
        c = self.config
        img = SPECKLE_GAIN * c.ir_gain * WALL_ALBEDO * self._pattern + 0.3 * c.ambient_dn
        return np.clip(np.rint(img * 128.0), 0, 65535).astype(np.uint16)


class _BoardScene:
    """scene='board': a calibration board in front of the wall, one pose per frame.

    Renders are cached per pose (the poses cycle), so after the first cycle a frame costs
    only its noise.
    """

    def __init__(self, cam: SyntheticCamera) -> None:
        from stereofas_ros.calibration import board_pose_sequence, make_board

        c = cam.config
        self.cam = cam
        self.board = make_board(c.board, c.board_cols, c.board_rows, c.board_spacing_m,
                                ring=c.board_ring and c.board == 'circles')
        rig = cam.rig
        self.poses = board_pose_sequence(c.board_poses, c.distance_m, c.seed, board=self.board,
                                         camera=rig.ir, others=[(rig.rgb, rig.T_rgb_from_ir)])
        self._cache: dict[int, tuple] = {}

    def pose_rgb(self, T_ir_from_board):  # noqa: N803
        ext = self.cam.rig.T_rgb_from_ir
        return type(ext).create(ext.R @ T_ir_from_board.R, ext.R @ T_ir_from_board.t + ext.t)

    def _view(self, model, T, wall_z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reflectance, Z (own frame) and board mask seen by one camera."""
        from stereofas_ros.calibration import board_coordinates, render_board

        refl = render_board(self.board, model, T, background=BACKGROUND_NIR)
        x, y, valid = board_coordinates(model, T)
        x0, y0, x1, y1 = self.board.extent()
        on = valid & (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        n = T.R[:, 2]  # plane n . X = n . t in the camera frame; Z = (n . t) / (n . ray)
        rays = model.pixel_rays()
        with np.errstate(divide='ignore', invalid='ignore'):
            z = (n @ T.t) / (n[0] * rays[..., 0] + n[1] * rays[..., 1] + n[2])
        on &= np.isfinite(z) & (z > 0) & (z < wall_z)
        return refl, np.where(on, z, wall_z).astype(np.float32), on

    def _geometry(self, k: int) -> tuple:
        if k not in self._cache:
            cam = self.cam
            T_ir = self.poses[k]
            ir = self._view(cam.rig.ir, T_ir, cam._bg_ir.z)
            rgb = self._view(cam.rig.rgb, self.pose_rgb(T_ir), cam._bg_rgb.s)
            pat = cam._speckle_pattern(ir[1])
            self._cache[k] = (ir, rgb, pat)
        return self._cache[k]

    def render(self, index: int) -> SyntheticFrame:
        cam, c = self.cam, self.cam.config
        (refl, z, mask), (refl_c, s_c, mask_c), pat = self._geometry(index % len(self.poses))
        rng = np.random.default_rng([c.seed, index])
        gain = np.float32(c.ir_gain)
        dist2 = np.float32(c.distance_m ** 2)
        lit = refl * (dist2 / (z * z))
        ir = gain * lit + np.float32(c.ambient_dn)
        ir += np.float32(c.noise_dn) * cam._noise(cam._noise_ir, rng, z.shape)
        speckle = (np.float32(SPECKLE_GAIN) * gain) * lit * pat + np.float32(0.3 * c.ambient_dn)
        speckle += np.float32(c.noise_dn) * cam._noise(cam._noise_ir, rng, z.shape)
        rgb = np.repeat(refl_c[..., None], 3, axis=2) * np.float32(0.85 * 255.0)
        rgb += np.float32(1.5 * c.noise_dn) * cam._noise(cam._noise_rgb, rng, rgb.shape)
        ir_c = gain * refl_c * (dist2 / (s_c * s_c)) + np.float32(c.ambient_dn)
        return SyntheticFrame(
            index=index, time_s=index / c.fps, rgb=_to_u8(rgb), ir=_to_u8(ir),
            speckle=_to_u8(speckle), depth_ir=z, disparity=cam.disparity(z), depth_rgb=s_c,
            ir_in_rgb=_to_u8(ir_c), face_mask=mask, face_mask_rgb=mask_c,
        )

    def pose(self, index: int):
        """T_ir_from_board of frame ``index``."""
        return self.poses[index % len(self.poses)]


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(img + 0.5, 0.0, 255.0).astype(np.uint8)
