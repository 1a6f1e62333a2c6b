"""The contract of DESIGN.md in one place: topic names and types, encodings, frame ids, the
IR bit depth, file and folder modes, and the names of a session's files and keys.

Everything else imports these names; nothing here imports anything of the package.
"""

from __future__ import annotations

# -- message types (rosbag2 / rosbags names) ----------------------------------------------
IMAGE = 'sensor_msgs/msg/Image'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
POINT_CLOUD = 'sensor_msgs/msg/PointCloud2'
TRANSFORM = 'geometry_msgs/msg/TransformStamped'
DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'

# -- topics, relative to the camera namespace ---------------------------------------------
DEFAULT_NAMESPACE = 'camera'
RAW_TOPICS = ('rgb/image_raw', 'rgb/camera_info', 'ir/image_raw', 'ir/camera_info',
              'speckle/image_raw', 'speckle/camera_info')
DEPTH_TOPICS = ('depth/image_raw', 'depth/camera_info')
ALIGNED_TOPICS = ('aligned/depth/image_raw', 'aligned/ir/image_raw', 'aligned/rgbi/image_raw',
                  'aligned/camera_info')
FRAME_TOPICS = RAW_TOPICS + DEPTH_TOPICS + ALIGNED_TOPICS
EXTRINSICS_TOPIC = 'extrinsics/ir_to_rgb'
POINTS_TOPIC = 'aligned/points'
KNOWN_TOPICS = FRAME_TOPICS + (EXTRINSICS_TOPIC, POINTS_TOPIC)
# diagnostic_msgs/DiagnosticArray from every node (absolute: the ROS convention, one topic for
# the whole graph); a recorder's 'auto' records it beside RECORDED_TOPICS.
DIAGNOSTICS_TOPIC = '/diagnostics'
# What a recorder's 'auto' records: every topic but the point cloud (6 MB a frame, derivable
# from aligned depth + RGB + the calibration).
RECORDED_TOPICS = FRAME_TOPICS + (EXTRINSICS_TOPIC,)


def topic_type(rel: str) -> str:
    """The message type of a relative topic name of the contract."""
    if rel == EXTRINSICS_TOPIC:
        return TRANSFORM
    if rel == POINTS_TOPIC:
        return POINT_CLOUD
    return IMAGE if rel.endswith('image_raw') else CAMERA_INFO


# -- frames -------------------------------------------------------------------------------
RGB_FRAME = 'camera_rgb_optical_frame'
IR_FRAME = 'camera_ir_optical_frame'

# -- encodings each stream may carry ------------------------------------------------------
RGB_ENCODINGS = ('rgb8', 'bgr8')
IR_ENCODINGS = ('mono8', 'mono16')
SPECKLE_ENCODINGS = ('mono8', 'mono16', '8UC1', '16UC1')
DEPTH_ENCODINGS = ('16UC1', 'mono16')
RGBI_ENCODINGS = ('8UC4', 'rgba8')
DEPTH_ENCODING = '16UC1'  # millimetres, 0 = invalid (REP 118)
RGBI_ENCODING = '8UC4'    # R, G, B, IR960
IR_BITS = 10  # significant bits of a mono16 IR image (the module's 10-bit sensor)

# -- bounds on what sizes memory (checked before any allocation) --------------------------
MAX_IMAGE_SIZE = 8192  # px, the largest width and height of an image or a camera_info
MAX_TEXT_FILE_BYTES = 1 << 20  # a calibration, session, metadata or parameter YAML file

# -- files --------------------------------------------------------------------------------
DIR_MODE = 0o700   # session, bag and calibration folders: biometric data
FILE_MODE = 0o600
SESSION_YAML = 'session.yaml'
SESSION_KEY = 'stereofas.session'  # the bag's custom data key holding the session metadata
BAG_DIR = 'bag'
CALIBRATION_DIR = 'calibration'
