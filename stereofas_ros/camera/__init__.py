"""Camera models (pinhole + Brown distortion), extrinsics, their YAML files and the rig."""

from stereofas_ros.camera.camera_info import camera_model_from_info
from stereofas_ros.camera.extrinsics import (
    Extrinsics,
    extrinsics_from_transform,
    matrix_from_quaternion,
    quaternion_from_matrix,
)
from stereofas_ros.camera.files import (
    camera_model_from_dict,
    camera_model_to_dict,
    camera_model_to_yaml,
    extrinsics_from_dict,
    extrinsics_to_yaml,
    load_camera_model,
    load_extrinsics,
    load_yaml,
    save_camera_model,
    save_extrinsics,
)
from stereofas_ros.camera.model import (
    IDENTITY9,
    CameraModel,
    Distortion,
    DistortionModel,
    Intrinsics,
    check_image_size,
    distort_normalized,
    paper_order_to_opencv,
    undistort_normalized,
)
from stereofas_ros.camera.rig import (
    RIG_FILES,
    Projector,
    Rig,
    default_rig_dir,
    load_projector,
    load_rig,
    save_projector,
    save_rig,
    share_dir,
)

__all__ = [
    'IDENTITY9', 'RIG_FILES', 'CameraModel', 'Distortion', 'DistortionModel', 'Extrinsics',
    'Intrinsics', 'Projector', 'Rig', 'camera_model_from_dict', 'camera_model_from_info',
    'camera_model_to_dict', 'camera_model_to_yaml', 'check_image_size', 'default_rig_dir',
    'distort_normalized',
    'extrinsics_from_dict', 'extrinsics_from_transform', 'extrinsics_to_yaml',
    'load_camera_model', 'load_extrinsics', 'load_projector', 'load_rig', 'load_yaml',
    'matrix_from_quaternion', 'paper_order_to_opencv', 'quaternion_from_matrix',
    'save_camera_model', 'save_extrinsics', 'save_projector', 'save_rig', 'share_dir',
    'undistort_normalized'
]
