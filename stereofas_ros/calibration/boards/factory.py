"""Any board (:data:`Board`) and :func:`make_board`, a board from the CLI's words."""

from __future__ import annotations

from stereofas_ros.calibration.boards.base import BoardKind
from stereofas_ros.calibration.boards.charuco import CharucoBoard
from stereofas_ros.calibration.boards.chessboard import ChessboardBoard
from stereofas_ros.calibration.boards.circle_grid import CircleGridBoard
from stereofas_ros.errors import CalibrationError

Board = CircleGridBoard | ChessboardBoard | CharucoBoard
"""Any calibration board: each has ``kind``, ``spacing_m``, ``object_points()``,
``extent()``, ``pattern_extent()``, ``ink(x, y, fp)`` and ``detect(image)``."""


def make_board(kind: str | BoardKind, cols: int, rows: int, spacing_m: float, *,
               marker_m: float | None = None, dictionary: str = '4X4_50',
               ring: bool = False, radius_m: float | None = None,
               inner_radius_m: float | None = None) -> Board:
    """A board from the CLI's words: ``circles|acircles|chessboard|charuco``, OpenCV's
    pattern size (circles per row and column; inner corners; ChArUco squares) and spacing.
    ``ring`` (or an ``inner_radius_m``): the circles are rings (the paper's board)."""
    try:
        k = BoardKind(kind) if isinstance(kind, str) else kind
    except ValueError:
        raise CalibrationError(
            f'expected a board in {[b.value for b in BoardKind]}, got {kind!r}'
        ) from None
    if k is BoardKind.CIRCLES:
        return CircleGridBoard(cols, rows, spacing_m, asymmetric=False,
                               ring=ring or inner_radius_m is not None, radius_m=radius_m,
                               inner_radius_m=inner_radius_m)
    if k is BoardKind.ACIRCLES:
        return CircleGridBoard(cols, rows, spacing_m, asymmetric=True, radius_m=radius_m)
    if k is BoardKind.CHESSBOARD:
        return ChessboardBoard(cols, rows, spacing_m)
    return CharucoBoard(cols, rows, spacing_m, marker_m if marker_m else 0.7 * spacing_m,
                        dictionary)
