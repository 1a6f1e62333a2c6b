"""Sessions: metadata, the session folder and its session.yaml, the calibration copy, and
the SessionWriter that owns them."""

from stereofas_ros.session.bag_session import (
    SessionInfo,
    bag_session_info,
    complete_session_yaml,
    session_folder,
    session_of,
)
from stereofas_ros.session.calibration_copy import (
    copy_calibration,
)
from stereofas_ros.session.folder import (
    MAX_FOLDER_SUFFIX,
    create_session_dir,
    session_folder_name,
)
from stereofas_ros.session.metadata import (
    ID_MAX_LEN,
    NOTES_MAX_LEN,
    SHORT_TEXT_MAX_LEN,
    AttackType,
    SessionMetadata,
    field_error,
    load_metadata,
    validate_id,
    validate_text,
)
from stereofas_ros.session.session_file import (
    SESSION_FORMAT,
    read_session_yaml,
    session_to_dict,
    write_session_yaml,
)
from stereofas_ros.session.writer import (
    SessionWriter,
    pipeline_section,
)

__all__ = [
    'AttackType',
    'ID_MAX_LEN',
    'MAX_FOLDER_SUFFIX',
    'NOTES_MAX_LEN',
    'SESSION_FORMAT',
    'SHORT_TEXT_MAX_LEN',
    'SessionInfo',
    'SessionMetadata',
    'SessionWriter',
    'bag_session_info',
    'complete_session_yaml',
    'copy_calibration',
    'create_session_dir',
    'field_error',
    'load_metadata',
    'pipeline_section',
    'read_session_yaml',
    'session_folder',
    'session_folder_name',
    'session_of',
    'session_to_dict',
    'validate_id',
    'validate_text',
    'write_session_yaml',
]
