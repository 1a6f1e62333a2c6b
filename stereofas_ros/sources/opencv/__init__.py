"""OpenCV as a frame source: UVC / V4L2 devices, video files and image sequences (16-bit
PNG, FFV1), per-stream pixel formats, pairing by capture time, reopening vanished devices."""

from stereofas_ros.sources.opencv.config import IR_FORMATS, Kind, StreamConfig, kind_of
from stereofas_ros.sources.opencv.pairing import Pairer
from stereofas_ros.sources.opencv.source import OpenCVSource
from stereofas_ros.sources.opencv.stream import Stream, colour_frame, ir_frame, open_capture

__all__ = [
    'IR_FORMATS', 'Kind', 'OpenCVSource', 'Pairer', 'Stream', 'StreamConfig', 'colour_frame',
    'ir_frame', 'kind_of', 'open_capture',
]
