"""The per-frame pipeline: frame sets, the depth and alignment stages, synchronisers."""

from stereofas_ros.pipeline.sync import (
    ApproximateSynchronizer,
    ExactSynchronizer,
    SyncedSet,
    make_synchronizer,
)

__all__ = [
    'ApproximateSynchronizer',
    'ExactSynchronizer',
    'SyncedSet',
    'make_synchronizer',
]
