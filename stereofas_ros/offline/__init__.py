"""Offline work on recorded sessions, without a ROS graph: the frames of a bag grouped by
capture stamp, depth and D2C per frame on the same pipeline stages as the live nodes (with the
stage parameters the session recorded), and the tools built on them: process, export,
preview."""

from stereofas_ros.offline.calibration import (
    OfflineCalibration,
    read_extrinsics_topic,
    resolve_calibration,
    write_calibration,
)
from stereofas_ros.offline.export import (
    INDEX_COLUMNS,
    export_bag,
    frame_file_name,
    write_private,
)
from stereofas_ros.offline.frame_processor import (
    EXPORT_IMAGES,
    EXPORT_RAW_IMAGES,
    FrameProcessor,
    FrameResult,
    encode_png,
)
from stereofas_ros.offline.frames import (
    MAX_PENDING_FRAMES,
    Frame,
    FrameGrouper,
    header_stamp_ns,
)
from stereofas_ros.offline.messages import (
    HOST_IS_BIGENDIAN,
    camera_info_message,
    decode,
    encode,
    image_message,
    make_header,
    with_header,
)
from stereofas_ros.offline.params import (
    STAGES,
    choose_params,
    load_params_file,
    params_from_section,
)
from stereofas_ros.offline.pool import (
    SLOT_BYTES,
    FramePool,
    mp_context,
    warm_up_workers,
)
from stereofas_ros.offline.preview import (
    LABEL_H,
    PANELS,
    colorize_depth,
    depth_edges,
    depth_range_mm,
    preview_bag,
    preview_image,
)
from stereofas_ros.offline.process import (
    process_bag,
)
from stereofas_ros.offline.reading import (
    OpenedBag,
    iter_frames,
    open_bag,
    push_message,
)
from stereofas_ros.offline.report import (
    Progress,
    Report,
)
from stereofas_ros.offline.synthetic_session import (
    record_synthetic_session,
)
from stereofas_ros.offline.topics import (
    camera_topics,
)

__all__ = [
    'EXPORT_IMAGES',
    'EXPORT_RAW_IMAGES',
    'Frame',
    'FrameGrouper',
    'FramePool',
    'FrameProcessor',
    'FrameResult',
    'HOST_IS_BIGENDIAN',
    'INDEX_COLUMNS',
    'LABEL_H',
    'MAX_PENDING_FRAMES',
    'OfflineCalibration',
    'OpenedBag',
    'PANELS',
    'Progress',
    'Report',
    'SLOT_BYTES',
    'STAGES',
    'camera_info_message',
    'camera_topics',
    'choose_params',
    'colorize_depth',
    'decode',
    'depth_edges',
    'depth_range_mm',
    'encode',
    'encode_png',
    'export_bag',
    'frame_file_name',
    'header_stamp_ns',
    'image_message',
    'iter_frames',
    'load_params_file',
    'make_header',
    'mp_context',
    'open_bag',
    'params_from_section',
    'preview_bag',
    'preview_image',
    'process_bag',
    'push_message',
    'read_extrinsics_topic',
    'record_synthetic_session',
    'resolve_calibration',
    'warm_up_workers',
    'with_header',
    'write_calibration',
    'write_private',
]
