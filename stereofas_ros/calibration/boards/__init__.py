"""Calibration boards: object points, detectors, an analytic ray-cast renderer and poses.

Board frame: origin at the first object point (the top-left circle centre or inner corner; for
ChArUco the board's outer top-left corner, as OpenCV defines it), x to the right, y down,
z = 0 on the board, metres. A camera looking at the printed side sees x to the right and y
down when the board is upright, so ``T_cam_from_board`` of an upright board is about I.

Boards (frozen dataclasses, each with a pure ``object_points()`` and ``detect(image)``):

- :class:`CircleGridBoard`: symmetric or asymmetric circle grid; ``ring=True`` is the paper's
  ring board (a symmetric grid of rings). Circles and rings are found dark on light *and*
  light on dark, in RGB, grey, and dim / unevenly lit 16-bit 960 nm IR images.
- :class:`ChessboardBoard`: ``cols`` x ``rows`` inner corners (OpenCV's pattern size).
- :class:`CharucoBoard`: ``squares_x`` x ``squares_y`` squares with ArUco markers (OpenCV's
  ``cv2.aruco``, present in opencv-python-headless 5.1's main module); partial views count.

Each board has several named detectors (``board.methods``; ``detect(image, methods=...)``
runs a subset): circle grids ``blobs`` (our sub-pixel blobs of both polarities and two
normalisation windows, OpenCV's grid finders on them and the lattice finder) and ``opencv``
(OpenCV's ``findCirclesGrid`` on its own blob detectors, one tuned to the image size and its
default one, both polarities, with and without clustering); chessboards ``sb``
(``findChessboardCornersSB``) and ``classic`` (``findChessboardCorners`` + ``cornerSubPix``);
ChArUco ``opencv`` (OpenCV's default parameters) and ``upsampled`` (sub-pixel markers on the
image upsampled 1x, 2x, 3x). Every answer is labelled canonically and the one that fits the
board's homography best (ChArUco: with the most corners) is kept (``candidates``); the
eccentricity correction and the saddle refinement apply to whichever wins, and
``Detection.method`` names it.

A detector returns a :class:`Detection`: ``ok``, the image points ordered as the object
points it lists, the board point ids (ChArUco) and, when not ok, the ``reason``.

Symmetric patterns (grids, chessboards) look the same after a half turn, so their detectors
order the points for an upright board: the labelling is chosen (among the board's symmetries)
so that the board's +x axis points as nearly as possible to the image's +u and the view is not
mirrored. Boards held with a roll of less than +-45 deg (+-90 deg for non-square grids) are
therefore labelled as their physical points; two cameras of a rig always agree.

Accuracy on rendered 640x480 / 640x400 views (tilts up to 40 deg, blur 0.8-0.9 px, 1 %
noise, uneven IR lighting): circle and ring centres within 0.06 px of the projected centres
(after the perspective-bias correction, :func:`correct_eccentricity`), chessboard and ChArUco
corners within 0.06 px (saddle-point refinement, :func:`refine_saddle`).

The renderer (:func:`render_board`) ray casts every pixel of a :class:`CameraModel` (the
undistorted ray of each pixel centre, so the lens distortion is included), intersects the
ray with the board plane in closed form, and evaluates the board's pattern analytically over
``supersample`` x ``supersample`` sub-pixel boxes per pixel, each box's ink coverage from the
signed distance to the pattern's edges (exact anti-aliasing of edges, no sampling noise;
~10-60 ms for 640x480). :func:`board_pose_sequence` gives varied, non-degenerate poses and
:func:`project_board` the ground-truth image points.

Modules: ``base`` (:class:`BoardKind`, :class:`Detection`, grey conversions), the board
families ``circle_grid``, ``chessboard``, ``charuco``, and ``factory`` (:data:`Board`,
:func:`make_board`); the detection helpers they share: ``candidates`` (the choice among
detectors), ``ordering`` (grid symmetries, the
canonical labelling, the homography Jacobian and residual), ``circles`` (blob centres,
OpenCV's grid finders, the eccentricity correction), ``lattice`` (a grid finder for strongly
foreshortened views), ``saddle`` (corner refinement); ``antialias`` and ``render`` (the
renderer) and ``poses`` (pose sequences).
"""

from stereofas_ros.calibration.boards.antialias import Footprint
from stereofas_ros.calibration.boards.base import BoardKind, Detection, to_gray_float, to_gray_u8
from stereofas_ros.calibration.boards.candidates import (
    Candidate,
    best_candidate,
    check_methods,
    make_candidate,
)
from stereofas_ros.calibration.boards.charuco import CharucoBoard
from stereofas_ros.calibration.boards.chessboard import ChessboardBoard
from stereofas_ros.calibration.boards.circle_grid import CircleGridBoard
from stereofas_ros.calibration.boards.circles import correct_eccentricity
from stereofas_ros.calibration.boards.factory import Board, make_board
from stereofas_ros.calibration.boards.ordering import canonical_order, jacobian_at
from stereofas_ros.calibration.boards.poses import board_pose_sequence, views_tilt_deg
from stereofas_ros.calibration.boards.render import board_coordinates, project_board, render_board
from stereofas_ros.calibration.boards.saddle import refine_saddle

__all__ = [
    'Board',
    'BoardKind',
    'Candidate',
    'CharucoBoard',
    'ChessboardBoard',
    'CircleGridBoard',
    'Detection',
    'Footprint',
    'best_candidate',
    'board_coordinates',
    'board_pose_sequence',
    'canonical_order',
    'check_methods',
    'correct_eccentricity',
    'jacobian_at',
    'make_board',
    'make_candidate',
    'project_board',
    'refine_saddle',
    'render_board',
    'to_gray_float',
    'to_gray_u8',
    'views_tilt_deg',
]
