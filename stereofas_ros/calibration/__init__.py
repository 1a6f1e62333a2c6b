"""Calibration boards (detection, rendering, poses), Zhang calibration, its quality gates,
files and report.

Modules: ``boards`` (a subpackage: the board families, their detectors, the renderer and
pose sequences), ``zhang`` (mono and stereo calibration), ``lens_model`` (the distortion
model chosen by the held-out error, per-parameter uncertainties), ``quality`` (the gates and the
figures they judge), ``results`` (what a calibration gives), ``files`` (the calibration folder:
YAMLs, summary.yaml, the refusal rules) and ``report`` (the report image).
"""

from stereofas_ros.calibration.boards import (
    Board,
    BoardKind,
    CharucoBoard,
    ChessboardBoard,
    CircleGridBoard,
    Detection,
    Footprint,
    board_coordinates,
    board_pose_sequence,
    canonical_order,
    correct_eccentricity,
    jacobian_at,
    make_board,
    project_board,
    refine_saddle,
    render_board,
    to_gray_float,
    to_gray_u8,
    views_tilt_deg,
)
from stereofas_ros.calibration.files import (
    EXTRINSICS_FILE,
    REPORT_FILE,
    SUMMARY_FILE,
    WORSE_RATIO,
    calibration_problems,
    read_summary,
    summary_dict,
    write_calibration,
)
from stereofas_ros.calibration.lens_model import (
    UNCERTAIN_FRACTION,
    LensModel,
    ModelChoice,
    choose_model,
    held_out_error,
    parse_model,
)
from stereofas_ros.calibration.quality import (
    DEFAULT_GATES,
    QualityGates,
    points_coverage,
    view_tilt_deg,
)
from stereofas_ros.calibration.report import (
    HEADER_H,
    PANEL_H,
    PANEL_W,
    render_report,
    report_png,
    report_size,
)
from stereofas_ros.calibration.results import (
    CalibrationResults,
    MonoResult,
    StereoResult,
)
from stereofas_ros.calibration.zhang import (
    calibrate_mono,
    calibrate_stereo,
    calibrate_views,
    image_size_of,
    optical_frame,
)

__all__ = [
    'Board',
    'BoardKind',
    'CalibrationResults',
    'CharucoBoard',
    'ChessboardBoard',
    'CircleGridBoard',
    'DEFAULT_GATES',
    'Detection',
    'EXTRINSICS_FILE',
    'Footprint',
    'HEADER_H',
    'LensModel',
    'ModelChoice',
    'MonoResult',
    'PANEL_H',
    'PANEL_W',
    'QualityGates',
    'REPORT_FILE',
    'SUMMARY_FILE',
    'StereoResult',
    'UNCERTAIN_FRACTION',
    'WORSE_RATIO',
    'board_coordinates',
    'board_pose_sequence',
    'calibrate_mono',
    'calibrate_stereo',
    'calibrate_views',
    'calibration_problems',
    'canonical_order',
    'choose_model',
    'correct_eccentricity',
    'held_out_error',
    'image_size_of',
    'jacobian_at',
    'make_board',
    'optical_frame',
    'parse_model',
    'points_coverage',
    'project_board',
    'read_summary',
    'refine_saddle',
    'render_board',
    'render_report',
    'report_png',
    'report_size',
    'summary_dict',
    'to_gray_float',
    'to_gray_u8',
    'view_tilt_deg',
    'views_tilt_deg',
    'write_calibration',
]
