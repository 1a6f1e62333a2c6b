"""Sessions: metadata, the session folder and its session.yaml."""

from stereofas_ros.session.metadata import (
    ID_MAX_LEN,
    MAX_FOLDER_SUFFIX,
    NOTES_MAX_LEN,
    SESSION_FORMAT,
    SHORT_TEXT_MAX_LEN,
    AttackType,
    SessionMetadata,
    copy_calibration,
    create_session_dir,
    load_metadata,
    read_session_yaml,
    session_folder_name,
    session_to_dict,
    validate_id,
    validate_text,
    write_session_yaml,
)

__all__ = [
    'AttackType',
    'ID_MAX_LEN',
    'MAX_FOLDER_SUFFIX',
    'NOTES_MAX_LEN',
    'SESSION_FORMAT',
    'SHORT_TEXT_MAX_LEN',
    'SessionMetadata',
    'copy_calibration',
    'create_session_dir',
    'load_metadata',
    'read_session_yaml',
    'session_folder_name',
    'session_to_dict',
    'validate_id',
    'validate_text',
    'write_session_yaml',
]
