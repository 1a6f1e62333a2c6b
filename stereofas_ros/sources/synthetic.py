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

The parts, one module each: what it shows (``synthetic_config``), what the presentations are
made of (``materials``), the face (``face``), the scene's geometry and motion (``scene``), the
dot patterns (``patterns``) and the projector (``projector``), the sensors' exposure and
noise (``exposure``), the calibration-board scene (``board_scene``). This module renders.
"""

from __future__ import annotations

import math

import numpy as np

from stereofas_ros.camera import Rig
from stereofas_ros.sources.base import Capture
from stereofas_ros.sources.board_scene import BoardScene
from stereofas_ros.sources.exposure import Exposure
from stereofas_ros.sources.patterns import PATTERN_DIR, load_pattern
from stereofas_ros.sources.projector import SpeckleProjector
from stereofas_ros.sources.scene import (
    Background,
    Pose,
    Presentation,
    background_ir,
    background_rgb,
    head_pose,
)
from stereofas_ros.sources.synthetic_config import SceneKind, SyntheticConfig
from stereofas_ros.sources.synthetic_frame import SyntheticFrame

__all__ = ['PATTERN_DIR', 'SyntheticCamera', 'SyntheticSource']

RgbView = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]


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
        self.presentation_model = Presentation(c.material)
        self.optics = self.presentation_model.optics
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
        self.projector = SpeckleProjector(
            rig, load_pattern(c.pattern, ir.width, ir.height, c.seed),
            self.optics.speckle_blur_px)
        self.exposure = Exposure(c, (ir.height, ir.width), (rgb.height, rgb.width))
        self._bg_ir: Background = background_ir(c, self._ir_a)
        self._bg_rgb: Background = background_rgb(c, self._rgb_origin, self._rgb_dir)
        self._bg_speckle_pat = self.projector.pattern_at(self._bg_ir.z)
        self.board_scene = (BoardScene(rig, c, self.projector, self.exposure, self._bg_ir.z,
                                       self._bg_rgb.s)
                            if c.scene is SceneKind.BOARD else None)

    # -- geometry -------------------------------------------------------------------------

    @property
    def fb(self) -> float:
        """f * b in pixel-metres (IR fx times the projector baseline)."""
        return self.projector.fb

    def pose(self, index: int) -> Pose:
        """Head / sheet pose at frame ``index``: slight sway, nod, roll and yaw."""
        return head_pose(self.config, self.config.time_s(index))

    def presentation(self, a: np.ndarray, b: np.ndarray, pose: Pose
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The presentation's surface at IR normalised coordinates (see
        :meth:`Presentation.surface_at`)."""
        return self.presentation_model.surface_at(a, b, pose)

    def surface(self, a: np.ndarray, b: np.ndarray, pose: Pose, z_bg: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The nearer of presentation and background along IR rays (see
        :meth:`Presentation.surface`)."""
        return self.presentation_model.surface(a, b, pose, z_bg)

    def appearance(self, coords: np.ndarray, mask: np.ndarray, bg: np.ndarray | None,
                   bg_nir: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """RGB albedo and 960 nm reflectance at texture coordinates (see
        :meth:`Presentation.appearance`)."""
        return self.presentation_model.appearance(coords, mask, bg, bg_nir)

    def disparity(self, z: np.ndarray) -> np.ndarray:
        """Speckle disparity (px, float32) of IR pixels at depth z: fb (1/z - 1/z0)."""
        return self.projector.disparity(z)

    def _region(self, pose: Pose, a_grid: np.ndarray, b_grid: np.ndarray, margin: float
                ) -> tuple[slice, slice] | None:
        if self.config.scene is SceneKind.PLANE:
            return None
        return self.presentation_model.region(pose, a_grid, b_grid, margin)

    # -- images ---------------------------------------------------------------------------

    def render(self, index: int) -> SyntheticFrame:
        """Render capture ``index`` (deterministic in seed and index)."""
        if self.board_scene is not None:
            return self.board_scene.render(index)
        c, exp = self.config, self.exposure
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
            pat[rs, cs] = self.projector.pattern_at(zr, rs, cs, mr)
        ir, speckle = exp.ir_images(exp.lit(nir, z), pat, rng)
        # A sheet is a plane: two steps converge to 1e-7 m; the face's relief needs four.
        s_c, z_c, mask_c, rgb_alb, nir_c = self._render_rgb(
            pose, iterations=2 if self.optics.flat else 4)
        return SyntheticFrame(
            index=index,
            time_s=c.time_s(index),
            rgb=exp.rgb_image(rgb_alb, rng),
            ir=ir,
            speckle=speckle,
            depth_ir=z,
            disparity=self.disparity(z),
            depth_rgb=s_c,
            ir_in_rgb=exp.ir_in_rgb(nir_c, z_c),
            face_mask=mask,
            face_mask_rgb=mask_c,
        )

    def _render_rgb(self, pose: Pose, iterations: int = 4) -> RgbView:
        """Ray cast the RGB pixels that can see the presentation; the rest see the wall.

        A ray is X(s) = o + s * dir in the IR frame, s being the point's Z in the RGB frame.
        Fixed-point iteration s <- (F(a, b) - o_z) / d_z converges in a few steps (the rays
        differ from IR rays only by the ~1 cm baseline). Returns s, IR-frame Z, mask, RGB
        albedo and 960 nm reflectance.
        """
        bg = self._bg_rgb
        assert bg.rgb is not None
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
        assert rgb_r is not None
        rgb[rs, cs], nir[rs, cs] = rgb_r, nir_r
        return s, z, mask, rgb, nir

    def reference_image(self) -> np.ndarray:
        """(H, W) uint16: the speckle image of a white wall at z0, noise-free (as if averaged
        over many frames). Units: the 8-bit stream's DN x 128 (no saturation)."""
        return self.exposure.reference(self.projector.pattern)


class SyntheticSource:
    """The embedded synthetic camera as a driver source.

    loop_frames: 0 renders every frame when it is grabbed (about 15 ms of CPU at 640x480);
    N > 0 renders frames 0..N-1 once, here, and plays them in a loop, so that a benchmark of
    the pipeline measures what a real sensor would cost (the sensor renders nothing).
    """

    def __init__(self, rig: Rig, config: SyntheticConfig, loop_frames: int = 0) -> None:
        self.camera = SyntheticCamera(rig, config)
        self.loop = [self._render(i) for i in range(max(0, int(loop_frames)))]

    def _render(self, index: int) -> Capture:
        f = self.camera.render(index)
        return Capture(rgb=f.rgb, ir=f.ir, speckle=f.speckle)

    def grab(self, index: int) -> Capture:
        return self.loop[index % len(self.loop)] if self.loop else self._render(index)

    def reference_image(self) -> np.ndarray:
        return self.camera.reference_image()

    def close(self) -> None:
        pass
