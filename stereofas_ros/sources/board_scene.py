"""scene='board': a calibration board in front of the wall, a new pose every frame, seen by
both cameras of the rig through their distortion (what the calibration tests and the
calibration node's demo record)."""

from __future__ import annotations

import numpy as np

from stereofas_ros.calibration import (
    board_coordinates,
    board_pose_sequence,
    make_board,
    render_board,
)
from stereofas_ros.camera import CameraModel, Extrinsics, Rig
from stereofas_ros.sources.exposure import Exposure
from stereofas_ros.sources.materials import BACKGROUND_NIR
from stereofas_ros.sources.projector import SpeckleProjector
from stereofas_ros.sources.synthetic_config import SyntheticConfig
from stereofas_ros.sources.synthetic_frame import SyntheticFrame

View = tuple[np.ndarray, np.ndarray, np.ndarray]  # reflectance, Z (own frame), board mask


class BoardScene:
    """The board at ``config.board_poses`` poses (cycling), in front of a static wall.

    wall_ir_z: (H, W) the wall's Z along each IR ray; wall_rgb_s: (Hc, Wc) its RGB-frame Z
    along each RGB ray. Renders are cached per pose, so after the first cycle a frame costs
    only its noise.
    """

    def __init__(self, rig: Rig, config: SyntheticConfig, projector: SpeckleProjector,
                 exposure: Exposure, wall_ir_z: np.ndarray, wall_rgb_s: np.ndarray) -> None:
        c = config
        self.rig, self.config = rig, config
        self.projector, self.exposure = projector, exposure
        self._wall_ir_z, self._wall_rgb_s = wall_ir_z, wall_rgb_s
        self.board = make_board(c.board, c.board_cols, c.board_rows, c.board_spacing_m,
                                ring=c.board_ring and c.board == 'circles')
        self.poses = board_pose_sequence(c.board_poses, c.distance_m, c.seed, board=self.board,
                                         camera=rig.ir, others=[(rig.rgb, rig.T_rgb_from_ir)])
        self._cache: dict[int, tuple[View, View, np.ndarray]] = {}

    def pose(self, index: int) -> Extrinsics:
        """T_ir_from_board of frame ``index``."""
        return self.poses[index % len(self.poses)]

    def pose_rgb(self, T_ir_from_board: Extrinsics) -> Extrinsics:  # noqa: N803
        """T_rgb_from_board of a board pose given in the IR frame."""
        ext = self.rig.T_rgb_from_ir
        return Extrinsics.create(ext.R @ T_ir_from_board.R,
                                 ext.R @ T_ir_from_board.t + ext.t)

    def _view(self, model: CameraModel, T: Extrinsics, wall_z: np.ndarray) -> View:  # noqa: N803
        """Reflectance, Z (own frame) and board mask seen by one camera."""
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

    def _geometry(self, k: int) -> tuple[View, View, np.ndarray]:
        if k not in self._cache:
            T_ir = self.poses[k]  # noqa: N806
            ir = self._view(self.rig.ir, T_ir, self._wall_ir_z)
            rgb = self._view(self.rig.rgb, self.pose_rgb(T_ir), self._wall_rgb_s)
            pat = self.projector.pattern_at(ir[1])
            self._cache[k] = (ir, rgb, pat)
        return self._cache[k]

    def render(self, index: int) -> SyntheticFrame:
        """Render capture ``index`` (deterministic in seed and index)."""
        c, exp = self.config, self.exposure
        (refl, z, mask), (refl_c, s_c, mask_c), pat = self._geometry(index % len(self.poses))
        rng = np.random.default_rng([c.seed, index])
        ir, speckle = exp.ir_images(exp.lit(refl, z), pat, rng)
        rgb = exp.rgb_image(np.repeat(refl_c[..., None], 3, axis=2), rng)
        return SyntheticFrame(
            index=index, time_s=c.time_s(index), rgb=rgb, ir=ir, speckle=speckle, depth_ir=z,
            disparity=self.projector.disparity(z), depth_rgb=s_c,
            ir_in_rgb=exp.ir_in_rgb(refl_c, s_c), face_mask=mask, face_mask_rgb=mask_c,
        )
