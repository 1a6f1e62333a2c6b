"""The per-frame pipeline: the depth and alignment stages with their parameters, the image
decoder, synchronisers, and the health figures of the streams (/diagnostics). Live nodes and
offline tools run frames through these alone."""

from stereofas_ros.pipeline.health import (
    LEVEL_NAMES,
    STALE_S,
    ErrorFigures,
    Health,
    HealthReport,
    HealthRule,
    Level,
    StreamFigures,
    StreamHealth,
    cdr_header_stamp_ns,
    judge,
)
from stereofas_ros.pipeline.images import (
    ENCODINGS,
    PixelFormat,
    image_array,
    image_shape,
    ir_pixels,
    pixel_format,
    rgb8,
)
from stereofas_ros.pipeline.params import (
    DESCRIPTIONS,
    AlignParams,
    PipelineParams,
    from_mapping,
)
from stereofas_ros.pipeline.remote_stages import RemoteAlignStage, RemoteDepthStage
from stereofas_ros.pipeline.stage_process import StageProcess
from stereofas_ros.pipeline.stage_threads import StageStats, StageThreads
from stereofas_ros.pipeline.stages import (
    AlignStage,
    DepthStage,
    check_model_size,
    load_depth_calibration,
    reference_for_size,
    sized_reference_path,
)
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
    'Health',
    'ErrorFigures',
    'HealthReport',
    'HealthRule',
    'LEVEL_NAMES',
    'STALE_S',
    'Level',
    'PipelineParams',
    'PixelFormat',
    'RemoteAlignStage',
    'RemoteDepthStage',
    'StageProcess',
    'StageStats',
    'StageThreads',
    'StreamFigures',
    'StreamHealth',
    'SyncedSet',
    'cdr_header_stamp_ns',
    'TimelineReset',
    'check_model_size',
    'from_mapping',
    'image_array',
    'image_shape',
    'ir_pixels',
    'load_depth_calibration',
    'judge',
    'make_synchronizer',
    'pixel_format',
    'reference_for_size',
    'rgb8',
    'sized_reference_path',
]
