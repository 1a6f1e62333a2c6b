"""Data sets from many sessions: the build (one task per session on Dask), the manifest,
subject-disjoint protocols, the report and a torch-free loader."""

from stereofas_ros.dataset.build import (
    SESSION_COLUMNS,
    BuildSummary,
    build_dataset,
)
from stereofas_ros.dataset.cluster import (
    dask_client,
    run_tasks,
)
from stereofas_ros.dataset.fingerprint import (
    hash_files,
    hash_tree,
    session_fingerprint,
)
from stereofas_ros.dataset.layout import (
    BUILD_YAML,
    CROP_IMAGES,
    CROPS_DIR,
    DATASET_YAML,
    FRAMES_PARQUET,
    MANIFEST_CSV,
    MANIFEST_PARQUET,
    PROTOCOLS_DIR,
    REPORT_HTML,
    SESSIONS_CSV,
    SESSIONS_DIR,
    SPLITS,
    find_sessions,
)
from stereofas_ros.dataset.loader import (
    MODALITIES,
    FASDataset,
    read_image,
)
from stereofas_ros.dataset.manifest import (
    MANIFEST_COLUMNS,
    MANIFEST_SCHEMA,
    MIN_QUALITY_KEYS,
    manifest_table,
    read_csv,
    read_parquet,
)
from stereofas_ros.dataset.options import (
    DETECT_EVERY,
    BuildOptions,
)
from stereofas_ros.dataset.report import (
    write_report,
)
from stereofas_ros.dataset.session_task import (
    SessionResult,
    build_session,
    face_rows,
)
from stereofas_ros.dataset.split import (
    GRANDTEST,
    SubjectSplit,
    parse_ratios,
    split_sizes,
    split_subjects,
    write_protocols,
)

__all__ = [
    'BUILD_YAML',
    'BuildOptions',
    'BuildSummary',
    'CROPS_DIR',
    'CROP_IMAGES',
    'DATASET_YAML',
    'DETECT_EVERY',
    'FASDataset',
    'FRAMES_PARQUET',
    'GRANDTEST',
    'MANIFEST_COLUMNS',
    'MANIFEST_CSV',
    'MANIFEST_PARQUET',
    'MANIFEST_SCHEMA',
    'MIN_QUALITY_KEYS',
    'MODALITIES',
    'PROTOCOLS_DIR',
    'REPORT_HTML',
    'SESSIONS_CSV',
    'SESSIONS_DIR',
    'SESSION_COLUMNS',
    'SPLITS',
    'SessionResult',
    'SubjectSplit',
    'build_dataset',
    'build_session',
    'dask_client',
    'face_rows',
    'find_sessions',
    'hash_files',
    'hash_tree',
    'manifest_table',
    'parse_ratios',
    'read_csv',
    'read_image',
    'read_parquet',
    'run_tasks',
    'session_fingerprint',
    'split_sizes',
    'split_subjects',
    'write_protocols',
    'write_report',
]
