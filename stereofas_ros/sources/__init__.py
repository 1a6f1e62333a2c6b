"""Frame sources behind the camera driver: the synthetic camera, OpenCV devices and files,
Orbbec modules and recordings (``sources.orbbec``)."""

from stereofas_ros.sources.base import Capture, DeviceCalibration, FrameSource
from stereofas_ros.sources.clock import DeviceClock
from stereofas_ros.sources.exposure import SPECKLE_GAIN
from stereofas_ros.sources.face import (
    FACE_HALF_H,
    FACE_HALF_W,
    HEAD_DEPTH,
    TEX_HALF_H,
    TEX_HALF_W,
    TEX_RES,
    face_texture,
    material_textures,
)
from stereofas_ros.sources.materials import (
    BACKGROUND_NIR,
    BACKGROUND_RGB,
    MATERIALS,
    WALL_ALBEDO,
    Material,
    MaterialOptics,
)
from stereofas_ros.sources.opencv import OpenCVSource, StreamConfig
from stereofas_ros.sources.orbbec import INSTALL_HINT, PLAYBACK_LASER, OrbbecConfig, OrbbecSource
from stereofas_ros.sources.patterns import PATTERN_DIR, load_pattern
from stereofas_ros.sources.synthetic import SyntheticCamera, SyntheticSource
from stereofas_ros.sources.synthetic_config import SceneKind, SyntheticConfig
from stereofas_ros.sources.synthetic_frame import SyntheticFrame, depth_to_mm

__all__ = [
    'BACKGROUND_NIR',
    'BACKGROUND_RGB',
    'Capture',
    'DeviceCalibration',
    'DeviceClock',
    'FACE_HALF_H',
    'FACE_HALF_W',
    'FrameSource',
    'HEAD_DEPTH',
    'INSTALL_HINT',
    'MATERIALS',
    'Material',
    'MaterialOptics',
    'OpenCVSource',
    'OrbbecConfig',
    'OrbbecSource',
    'PLAYBACK_LASER',
    'PATTERN_DIR',
    'SPECKLE_GAIN',
    'SceneKind',
    'StreamConfig',
    'SyntheticCamera',
    'SyntheticConfig',
    'SyntheticFrame',
    'SyntheticSource',
    'TEX_HALF_H',
    'TEX_HALF_W',
    'TEX_RES',
    'WALL_ALBEDO',
    'depth_to_mm',
    'face_texture',
    'load_pattern',
    'material_textures',
]
