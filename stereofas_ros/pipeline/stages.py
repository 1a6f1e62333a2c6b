"""The per-frame stages, the only depth and D2C per-frame code: the speckle_depth and
d2c_aligner nodes, ``stereofas process`` and the one-process acquisition all call these.

Each stage keeps what is costly to build (the matcher and its prepared reference, the D2C
index maps) and rebuilds it only when the calibration of a frame changes.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from stereofas_ros.align import AlignedFrame, DepthToColor, align_frame
from stereofas_ros.camera import (
    RIG_FILES,
    CameraModel,
    Extrinsics,
    Projector,
    default_rig_dir,
    load_projector,
)
from stereofas_ros.depth import (
    BinocularDepth,
    DepthResult,
    MatcherConfig,
    SpeckleDepth,
    load_reference_png,
)
from stereofas_ros.errors import StereofasError
from stereofas_ros.pipeline.params import AlignParams


def load_depth_calibration(projector_file: str | os.PathLike[str] = '', reference: str = '',
                           baseline_m: float = 0.0, z0_m: float = 0.0, monocular: bool = True
                           ) -> tuple[Projector, np.ndarray | None]:
    """The projector (baseline, z0) and, monocular, its reference speckle image, as the depth
    stage needs them: ``projector_file`` (empty: the shipped rig's), ``reference`` overriding
    the one the YAML names, ``baseline_m`` / ``z0_m`` overriding the YAML's when non-zero
    (binocular: ``baseline_m`` is the stereo baseline and required). StereofasError on any
    problem."""
    path = projector_file or str(default_rig_dir() / RIG_FILES['projector'])
    proj = load_projector(path)
    if baseline_m:
        proj = replace(proj, baseline_m=float(baseline_m))
    elif not monocular:
        raise StereofasError('expected baseline_m (the stereo baseline) in binocular mode,'
                             ' got 0')
    if z0_m:
        proj = replace(proj, z0_m=float(z0_m))
    if not monocular:
        return proj, None
    ref_path = reference or proj.reference
    if not ref_path:
        raise StereofasError(f'expected a reference image (parameter reference or the'
                             f' projector YAML {path}), got none')
    return replace(proj, reference=str(ref_path)), load_reference_png(Path(ref_path))


def sized_reference_path(reference: str | os.PathLike[str], width: int, height: int) -> Path:
    """Where the reference for a ``width`` x ``height`` stream lies beside ``reference``:
    ``<stem>_<W>x<H><suffix>`` (``reference.png`` -> ``reference_1280x800.png``)."""
    path = Path(reference)
    return path.with_name(f'{path.stem}_{width}x{height}{path.suffix}')


def reference_for_size(projector: Projector, reference: np.ndarray, width: int,
                       height: int) -> tuple[np.ndarray, Path | None]:
    """The reference of a ``width`` x ``height`` speckle stream: ``reference`` when it has
    that size, else the file beside the projector's reference named by
    :func:`sized_reference_path` (a reference is recorded at one resolution; rescaling one
    would not be the speckle image of that stream). Returns it and the file it came from
    (None: ``reference`` itself); StereofasError when there is none of that size."""
    if reference.shape == (height, width):
        return reference, None
    sized = sized_reference_path(projector.reference, width, height)
    if not sized.is_file():
        raise StereofasError(
            f'expected a reference of the speckle stream size {width}x{height}, got'
            f' {reference.shape[1]}x{reference.shape[0]} ({projector.reference}) and no'
            f' {sized.name} beside it: record one at this resolution (calibration_service)'
            ' or set the reference parameter')
    img = load_reference_png(sized)
    if img.shape != (height, width):
        raise StereofasError(f'expected {sized} of {width}x{height}, got'
                             f' {img.shape[1]}x{img.shape[0]}')
    return img, sized


def check_model_size(model: CameraModel, image: np.ndarray, what: str) -> None:
    """StereofasError unless the camera model is of the image's size."""
    if (model.width, model.height) != (image.shape[1], image.shape[0]):
        raise StereofasError(f'expected the {what} camera_info of the image size'
                             f' {image.shape[1]}x{image.shape[0]}, got'
                             f' {model.width}x{model.height}')


class DepthStage:
    """Speckle frame -> depth (16UC1 mm in the IR frame).

    Monocular (``reference`` given): the speckle image against the reference recorded at z0,
    z = z0 / (1 + z0 d / (f b)). Binocular (``reference`` None): a rectified left/right IR
    pair, z = f B / (d + doffs), B = ``projector.baseline_m``.
    """

    def __init__(self, projector: Projector, reference: np.ndarray | None,
                 config: MatcherConfig | None = None, doffs: float = 0.0) -> None:
        self.projector = projector
        self.reference = reference
        self.config = config or MatcherConfig()
        self.config.validate()
        self.doffs = doffs
        self.matcher: SpeckleDepth | BinocularDepth | None = None

    @property
    def monocular(self) -> bool:
        return self.reference is not None

    def _matcher_for(self, fx: float) -> SpeckleDepth | BinocularDepth:
        if self.matcher is None or self.matcher.fx != fx:
            if self.reference is not None:
                self.matcher = SpeckleDepth(fx, self.projector, self.reference, self.config)
            else:
                self.matcher = BinocularDepth(fx, self.projector.baseline_m, self.doffs,
                                              replace(self.config, min_disparity=0))
        return self.matcher

    def run(self, model: CameraModel, image: np.ndarray,
            right: np.ndarray | None = None) -> DepthResult:
        """Depth of one frame: ``image`` the speckle (monocular) or left (binocular) image,
        (H, W) uint8 / uint16, of the IR camera ``model``; ``right`` the right image."""
        matcher = self._matcher_for(model.intrinsics.fx)
        if isinstance(matcher, SpeckleDepth):
            ref = matcher.shape
            if image.shape != ref:
                raise StereofasError(f'expected speckle frames of the reference size'
                                     f' {ref[1]}x{ref[0]}, got {image.shape[1]}x'
                                     f'{image.shape[0]}')
            result = matcher.compute(image)
        else:
            if right is None:
                raise StereofasError('expected a right image in binocular mode, got none')
            result = matcher.compute(image, right)
        check_model_size(model, result.depth_mm, 'depth')
        return result

    def depth_mm(self, model: CameraModel, image: np.ndarray) -> np.ndarray:
        """Only the depth (uint16 mm) of :meth:`run` (monocular)."""
        return self.run(model, image).depth_mm


class AlignStage:
    """Depth (IR frame) + IR + RGB -> aligned depth, IR and RGBI in the RGB frame."""

    def __init__(self, params: AlignParams | None = None) -> None:
        self.params = params or AlignParams()
        self.params.validate()
        self.aligner: DepthToColor | None = None
        self.rebuilt = False  # the last run rebuilt the aligner (a new calibration)

    def run(self, depth_mm: np.ndarray, ir: np.ndarray, rgb: np.ndarray, ir_model: CameraModel,
            rgb_model: CameraModel, T_rgb_from_ir: Extrinsics) -> AlignedFrame:
        """One frame: depth_mm (H, W) uint16 and ir (H, W) uint8 / uint16 of ``ir_model``,
        rgb (Hc, Wc, 3) uint8 RGB of ``rgb_model``."""
        check_model_size(ir_model, depth_mm, 'depth')
        check_model_size(rgb_model, rgb, 'rgb')
        self.rebuilt = self.prepare(ir_model, rgb_model, T_rgb_from_ir)
        assert self.aligner is not None
        return align_frame(self.aligner, depth_mm, ir, rgb, self.params.ir_bits)

    def prepare(self, ir_model: CameraModel, rgb_model: CameraModel,
                T_rgb_from_ir: Extrinsics) -> bool:
        """Build the aligner for this calibration; True when it was (re)built."""
        options = self.params.d2c_options()
        if self.aligner is not None and self.aligner.matches(ir_model, rgb_model,
                                                             T_rgb_from_ir, options):
            return False
        self.aligner = DepthToColor(ir_model, rgb_model, T_rgb_from_ir, options)
        return True


# -- the stages as servers of a pipeline.StageProcess (made in the child process) ------------


def _opencv_threads(n: int) -> None:
    if n:
        import cv2

        cv2.setNumThreads(int(n))


def depth_server(projector: Projector, config: MatcherConfig, reference: np.ndarray,
                 opencv_threads: int = 0) -> Callable[..., dict[str, np.ndarray]]:
    """The monocular depth stage in a child process: ``speckle`` (H, W) and the IR ``model``
    -> ``{'depth_mm': ...}``, as :meth:`DepthStage.run`."""
    _opencv_threads(opencv_threads)
    stage = DepthStage(projector, reference, config)

    def run(speckle: np.ndarray, model: CameraModel) -> dict[str, np.ndarray]:
        return {'depth_mm': stage.run(model, speckle).depth_mm}

    return run


def align_server(params: AlignParams, opencv_threads: int = 0) -> Callable[..., dict[str, Any]]:
    """The align stage in a child process: the arguments of :meth:`AlignStage.run` ->
    aligned ``depth_mm``, ``ir``, ``rgbi``, the alignment's ``source_index`` and ``rebuilt``
    (:attr:`AlignStage.rebuilt`)."""
    _opencv_threads(opencv_threads)
    stage = AlignStage(params)

    def run(depth_mm: np.ndarray, ir: np.ndarray, rgb: np.ndarray, ir_model: CameraModel,
            rgb_model: CameraModel, T_rgb_from_ir: Extrinsics) -> dict[str, Any]:
        out = stage.run(depth_mm, ir, rgb, ir_model, rgb_model, T_rgb_from_ir)
        return {'depth_mm': out.depth_mm, 'ir': out.ir, 'rgbi': out.rgbi,
                'source_index': out.alignment.source_index, 'rebuilt': stage.rebuilt}

    return run
