"""The per-frame pipeline: the depth and alignment stages with their parameters, the image
decoder, synchronisers. Live nodes and offline tools run frames through these alone."""

from stereofas_ros.pipeline.images import (
    ENCODINGS,
    PixelFormat,
    image_array,
    image_shape,
    pixel_format,
    rgb8,
)
from stereofas_ros.pipeline.params import (
    DESCRIPTIONS,
    AlignParams,
    PipelineParams,
    from_mapping,
)
from stereofas_ros.pipeline.stages import AlignStage, DepthStage, check_model_size
from stereofas_ros.pipeline.sync import (
    RESET_AFTER_NS,
    ApproximateSynchronizer,
    ExactSynchronizer,
    SyncedSet,
    TimelineReset,
    make_synchronizer,
)

__all__ = [
    'DESCRIPTIONS',
    'ENCODINGS',
    'RESET_AFTER_NS',
    'AlignParams',
    'AlignStage',
    'ApproximateSynchronizer',
    'DepthStage',
    'ExactSynchronizer',
    'PipelineParams',
    'PixelFormat',
    'SyncedSet',
    'TimelineReset',
    'check_model_size',
    'from_mapping',
    'image_array',
    'image_shape',
    'make_synchronizer',
    'pixel_format',
    'rgb8',
]
