"""Speckle depth: the monocular matcher against a reference at z0, binocular depth, projector
and depth calibration.

Modules: geometry (depth <-> disparity, millimetres), config (MatcherConfig), binocular
(BinocularDepth, sgbm_disparity: semi-global matching of a rectified pair), matcher
(match_disparity, SpeckleDepth, DepthResult) and the matcher's stages:
prefilter (normalisation, PreparedImage), coarse (the StereoBM seed), refine (Lucas-Kanade
and propagation; warp: the reference warps), filters (ordering test, speckle filter, depth
edges), bands (threads), scratch (per-thread work arrays); reference (the reference PNG),
projector_calibration (f b and z0 from walls at known distances).
"""

from stereofas_ros.depth.binocular import BinocularDepth, sgbm_disparity
from stereofas_ros.depth.config import BINOCULAR_METHODS, PREFILTERS, MatcherConfig
from stereofas_ros.depth.geometry import (
    depth_from_disparity,
    depth_from_disparity_binocular,
    depth_to_mm,
    disparity_from_depth,
)
from stereofas_ros.depth.matcher import (
    DepthResult,
    SpeckleDepth,
    match_disparity,
)
from stereofas_ros.depth.prefilter import PreparedImage, as_float_dn, prefilter, prepare_image
from stereofas_ros.depth.projector_calibration import (
    ProjectorCalibration,
    calibrate_projector,
    measure_plane_disparity,
    save_projector_calibration,
)
from stereofas_ros.depth.reference import build_reference, load_reference_png, save_reference_png

__all__ = [
    'BINOCULAR_METHODS',
    'BinocularDepth',
    'DepthResult',
    'MatcherConfig',
    'PREFILTERS',
    'PreparedImage',
    'ProjectorCalibration',
    'SpeckleDepth',
    'as_float_dn',
    'build_reference',
    'calibrate_projector',
    'depth_from_disparity',
    'depth_from_disparity_binocular',
    'depth_to_mm',
    'disparity_from_depth',
    'load_reference_png',
    'match_disparity',
    'measure_plane_disparity',
    'prefilter',
    'prepare_image',
    'save_projector_calibration',
    'save_reference_png',
    'sgbm_disparity',
]
