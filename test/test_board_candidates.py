"""Detection as robust as OpenCV's (issue 12): every board runs several detectors
(``board.methods``) and keeps the answer that fits the board's homography best; on degraded
renders where our own detector misses the board, OpenCV's path finds it.

Renders: a 640x480 camera with barrel distortion (f = 520 px, k1 = -0.12, k2 = 0.05), the
board about half the image wide; the 6x6 disc grid under 7 % noise (views 1 and 4 of the
bench's 'noise' condition, bench/bench_detection.py), a chessboard under a 2.5 px blur.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from board_helpers import add_noise, blur, to_uint8

from stereofas_ros.calibration import boards as B
from stereofas_ros.calibration.boards import (
    Candidate,
    best_candidate,
    check_methods,
    make_candidate,
)
from stereofas_ros.camera import CameraModel, Distortion, DistortionModel, Intrinsics
from stereofas_ros.errors import CalibrationError

CAM = CameraModel(Intrinsics(520.0, 520.0, 322.5, 237.5, 640, 480),
                  Distortion(DistortionModel.PLUMB_BOB, (-0.12, 0.05, 0.0, 0.0, 0.0)), name='c')


def render(board, n: int, blur_px: float, noise: float, seed: int = 11):
    x0, _, x1, _ = board.extent()
    dist = CAM.intrinsics.fx * (x1 - x0) / (0.5 * CAM.width)
    poses = B.board_pose_sequence(n, dist, seed, board=board, camera=CAM, min_tilt_deg=15,
                                  max_tilt_deg=40, distance_jitter=0.1)
    return [(to_uint8(add_noise(blur(B.render_board(board, CAM, T), blur_px), noise, i)),
             B.project_board(board, CAM, T)) for i, T in enumerate(poses)]


def error_px(det: B.Detection, gt: np.ndarray) -> float:
    return float(np.linalg.norm(det.points - gt[det.ids], axis=1).max()) if det.ok else math.inf


def test_opencv_rescues_our_circle_detector_on_a_noisy_image():
    board = B.CircleGridBoard(6, 6, 0.03)
    assert board.methods == ('blobs', 'opencv')
    views = render(board, 5, 0.8, 0.07)
    for k in (1, 4):
        img, gt = views[k]
        ours = board.detect(img, ['blobs'])
        assert not ours.ok or error_px(ours, gt) > 1.0  # our blobs alone miss it
        both = board.detect(img)
        assert both.ok and both.method == 'opencv', both.reason
        assert error_px(both, gt) < 0.5
    img, gt = views[0]  # where ours finds it, the combination is as good as ours
    both, ours = board.detect(img), board.detect(img, ['blobs'])
    assert both.ok and error_px(both, gt) <= error_px(ours, gt) + 0.05


def test_chessboard_keeps_the_detector_that_finds_a_blurred_board():
    board = B.ChessboardBoard(9, 6, 0.03)
    assert board.methods == ('sb', 'classic')
    found = {m: 0 for m in ('sb', 'classic', 'both')}
    for img, gt in render(board, 3, 2.5, 0.01):
        for m, run in (('sb', ['sb']), ('classic', ['classic']), ('both', None)):
            found[m] += error_px(board.detect(img, run), gt) < 1.0
    assert found['both'] == 3
    assert found['both'] >= max(found['sb'], found['classic'])


def test_charuco_keeps_the_most_corners():
    board = B.CharucoBoard(8, 6, 0.035, 0.0245)
    assert board.methods == ('opencv', 'upsampled')
    img, gt = render(board, 1, 0.8, 0.01)[0]
    both = board.detect(img)
    alone = [board.detect(img, [m]) for m in board.methods]
    assert both.ok and len(both) == max(len(d) for d in alone)
    assert error_px(both, gt) < 0.5 and both.method in board.methods


def test_best_candidate_prefers_no_penalty_then_points_then_fit():
    obj = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [2, 0], [2, 1]], np.float64)
    pts = obj * 40.0 + 100.0
    rng = np.random.default_rng(0)
    good = make_candidate('a', obj, pts)
    noisy = make_candidate('b', obj, pts + rng.normal(0, 0.5, pts.shape))
    assert good.residual < 1e-6 < noisy.residual
    assert best_candidate([noisy, good]) is good
    penalised = make_candidate('c', obj, pts, penalty=True)
    assert best_candidate([penalised, noisy]) is noisy
    fewer = make_candidate('d', obj[:5], pts[:5], np.arange(5))
    assert best_candidate([fewer, noisy]) is noisy  # more points first (ChArUco)
    assert best_candidate([]) is None
    assert isinstance(good, Candidate) and good.ids.tolist() == list(range(6))


def test_unknown_detector_is_refused():
    assert check_methods(None, ('x', 'y')) == ('x', 'y')
    with pytest.raises(CalibrationError, match='expected detector methods among'):
        B.CircleGridBoard(6, 6, 0.03).detect(np.zeros((60, 80), np.uint8), ['hough'])
