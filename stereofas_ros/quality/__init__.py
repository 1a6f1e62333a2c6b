"""Face box and quality figures of an aligned frame (pure: numpy, OpenCV, scikit-image)."""

from stereofas_ros.quality.crops import (
    CROP_SCALE,
    CROP_SIZE,
    crop_box,
    crop_face,
)
from stereofas_ros.quality.detector import (
    DETECT_WIDTH,
    MIN_FACE_PX,
    detect_face,
    detect_faces,
)
from stereofas_ros.quality.face_box import (
    FaceBox,
    box_from_mask,
)
from stereofas_ros.quality.figures import (
    DARK_FRACTION,
    QUALITY_COLUMNS,
    FrameQuality,
    central_half,
    frame_quality,
    ir_full_scale,
    sharpness,
)

__all__ = [
    'CROP_SCALE',
    'CROP_SIZE',
    'DARK_FRACTION',
    'DETECT_WIDTH',
    'FaceBox',
    'FrameQuality',
    'MIN_FACE_PX',
    'QUALITY_COLUMNS',
    'box_from_mask',
    'central_half',
    'crop_box',
    'crop_face',
    'detect_face',
    'detect_faces',
    'frame_quality',
    'ir_full_scale',
    'sharpness',
]
