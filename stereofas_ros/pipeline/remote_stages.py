"""The depth and align stages run in a :class:`~.stage_process.StageProcess`, with the calls
of :class:`~.stages.DepthStage` and :class:`~.stages.AlignStage` that the one-process
acquisition makes (``depth_mm``; ``run`` and ``rebuilt``), so that it runs a stage in its own
thread or in a child process alike. Same code, same outputs: the child runs the stage classes
themselves (``stages.depth_server`` / ``align_server``)."""

from __future__ import annotations

import numpy as np

from stereofas_ros.align import AlignedFrame, Alignment
from stereofas_ros.camera import CameraModel, Extrinsics, Projector
from stereofas_ros.depth import MatcherConfig
from stereofas_ros.pipeline.params import AlignParams
from stereofas_ros.pipeline.stage_process import StageProcess

DEPTH_SERVER = 'stereofas_ros.pipeline.stages:depth_server'
ALIGN_SERVER = 'stereofas_ros.pipeline.stages:align_server'


class RemoteDepthStage:
    """Monocular depth in ``process`` (initialised here with the projector, the reference of
    the stream's size and the matcher's configuration)."""

    def __init__(self, process: StageProcess, projector: Projector, reference: np.ndarray,
                 config: MatcherConfig, opencv_threads: int = 0) -> None:
        self.projector, self.reference, self.config = projector, reference, config
        self._process = process
        process.init(DEPTH_SERVER, {'reference': reference}, projector=projector,
                     config=config, opencv_threads=opencv_threads)

    def depth_mm(self, model: CameraModel, image: np.ndarray) -> np.ndarray:
        depth: np.ndarray = self._process.call({'speckle': image}, model=model)['depth_mm']
        return depth


class RemoteAlignStage:
    """D2C of a frame in ``process`` (initialised here with ``params``)."""

    def __init__(self, process: StageProcess, params: AlignParams,
                 opencv_threads: int = 0) -> None:
        params.validate()
        self.params = params
        self.rebuilt = False
        self._process = process
        process.init(ALIGN_SERVER, params=params, opencv_threads=opencv_threads)

    def run(self, depth_mm: np.ndarray, ir: np.ndarray, rgb: np.ndarray, ir_model: CameraModel,
            rgb_model: CameraModel, T_rgb_from_ir: Extrinsics) -> AlignedFrame:
        out = self._process.call({'depth_mm': depth_mm, 'ir': ir, 'rgb': rgb},
                                 ir_model=ir_model, rgb_model=rgb_model,
                                 T_rgb_from_ir=T_rgb_from_ir)
        self.rebuilt = bool(out['rebuilt'])
        alignment = Alignment(out['depth_mm'], out['source_index'], depth_mm.shape[:2])
        return AlignedFrame(alignment, out['depth_mm'], out['ir'], out['rgbi'])
