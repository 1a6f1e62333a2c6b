"""Board detection rate under degradations: each detector of a board alone, their
combination (what ``board.detect`` does) and OpenCV's plain detector.

    python bench/bench_detection.py [--poses 10] [--out bench/results/detection.json]

Boards: a 6x6 symmetric grid of dark discs, the paper's 9x6 ring board, a 4x11 asymmetric
grid, a 9x6 chessboard, an 8x6 ChArUco board (4x4 markers, 0.7 of the square). Camera: a
640x480 pinhole, f = 520 px, barrel distortion k1 = -0.12, k2 = 0.05 (320x240, f = 260 px for
``small``). Each condition renders ``--poses`` poses (``board_pose_sequence``, seed 11; the
board about half the image wide) and degrades them (test/board_helpers.py):

- ``base``: tilts 15-40 deg, blur 0.8 px, 1 % noise;
- ``blur``: blur 2.5 px, 1 % noise;
- ``noise``: blur 0.8 px, 7 % noise;
- ``tilt60``: tilts 45-60 deg, blur 0.8 px, 1 % noise;
- ``ir``: uneven flood light (gain 0.12-1 over the image), 10-bit values in 16 bits, blur
  0.9 px, 1 % noise;
- ``small``: the 320x240 camera, the board far enough that its pitch (circle distance,
  square side) is ~20 px (circles 12 px across), blur 0.8 px, 2 % noise.

A view counts as found when the detector says ok and every point it returns is within 1 px
of the ground truth (ChArUco: at least 8 corners, by id; OpenCV's plain grids: each point
within 1 px of a distinct ground-truth point, its labelling differs). OpenCV's plain
detectors: ``findCirclesGrid`` with its default blob detector,
``findChessboardCorners`` with default flags, ``cv2.aruco.CharucoDetector`` with default
parameters.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT))

from board_helpers import add_noise, blur, to_uint8, to_uint16, uneven_lighting  # noqa: E402

from stereofas_ros.calibration import boards as B  # noqa: E402
from stereofas_ros.camera import (  # noqa: E402
    CameraModel,
    Distortion,
    DistortionModel,
    Intrinsics,
)

BOARDS = {
    'circles 6x6': B.CircleGridBoard(6, 6, 0.03),
    'ring 9x6': B.CircleGridBoard(9, 6, 0.03, ring=True),
    'acircles 4x11': B.CircleGridBoard(4, 11, 0.02, asymmetric=True),
    'chessboard 9x6': B.ChessboardBoard(9, 6, 0.03),
    'charuco 8x6': B.CharucoBoard(8, 6, 0.035, 0.0245),
}
CONDITIONS = ('base', 'blur', 'noise', 'tilt60', 'ir', 'small')


def camera(small: bool) -> CameraModel:
    s = 0.5 if small else 1.0
    w, h = int(640 * s), int(480 * s)
    intr = Intrinsics(520.0 * s, 520.0 * s, (w - 1) / 2 + 3 * s, (h - 1) / 2 - 2 * s, w, h)
    return CameraModel(intr, Distortion(DistortionModel.PLUMB_BOB,
                                        (-0.12, 0.05, 0.0, 0.0, 0.0)), name='bench')


def pitch_m(board) -> float:
    return board.pitch if isinstance(board, B.CircleGridBoard) else board.spacing_m


def views(board, cond: str, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(degraded image, ground-truth points (N, 2)) of ``n`` poses under ``cond``."""
    cam = camera(cond == 'small')
    x0, _, x1, _ = board.extent()
    if cond == 'small':
        dist = cam.intrinsics.fx * pitch_m(board) / 20.0
    else:
        dist = cam.intrinsics.fx * (x1 - x0) / (0.5 * cam.width)
    tilt = (45.0, 60.0) if cond == 'tilt60' else (15.0, 40.0)
    poses = B.board_pose_sequence(n, dist, 11, board=board, camera=cam, min_tilt_deg=tilt[0],
                                  max_tilt_deg=tilt[1], distance_jitter=0.1)
    out = []
    for i, T in enumerate(poses):
        img = B.render_board(board, cam, T)
        if cond == 'blur':
            img = to_uint8(add_noise(blur(img, 2.5), 0.01, i))
        elif cond == 'noise':
            img = to_uint8(add_noise(blur(img, 0.8), 0.07, i))
        elif cond == 'ir':
            lit = uneven_lighting(blur(img, 0.9), 0.88, gradient=(0.3, -0.2))
            img = to_uint16(add_noise(lit, 0.01, i), 1023)
        elif cond == 'small':
            img = to_uint8(add_noise(blur(img, 0.8), 0.02, i))
        else:
            img = to_uint8(add_noise(blur(img, 0.8), 0.01, i))
        out.append((img, B.project_board(board, cam, T)))
    return out


def ours(board, image: np.ndarray, gt: np.ndarray, methods: tuple[str, ...] | None) -> bool:
    det = board.detect(image, methods)
    if not det.ok:
        return False
    return bool(np.linalg.norm(det.points - gt[det.ids], axis=1).max() < 1.0)


def opencv_plain(board, image: np.ndarray, gt: np.ndarray) -> bool:
    g = B.to_gray_u8(image)
    if isinstance(board, B.CharucoBoard):
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board.cv_board).detectBoard(g)
        if ids is None or len(ids) < board.min_corners:
            return False
        err = np.linalg.norm(corners.reshape(-1, 2) - gt[ids.reshape(-1)], axis=1)
        return bool(err.max() < 1.0)
    if isinstance(board, B.ChessboardBoard):
        ok, pts = cv2.findChessboardCorners(g, board.pattern_size)
    else:
        flags = cv2.CALIB_CB_ASYMMETRIC_GRID if board.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
        # flags by keyword: the third positional argument is ``centers``
        ok, pts = cv2.findCirclesGrid(g, board.pattern_size, flags=flags)
    if not ok or pts is None:
        return False
    d = np.linalg.norm(pts.reshape(-1, 1, 2) - gt[None, :, :], axis=2)
    return bool(d.min(axis=1).max() < 1.0 and len(set(d.argmin(axis=1).tolist())) == len(gt))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--poses', type=int, default=10)
    ap.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'detection.json')
    args = ap.parse_args()
    rates: dict[str, dict[str, dict[str, float]]] = {}
    t0 = time.perf_counter()
    for name, board in BOARDS.items():
        columns = [*board.methods, 'combined', 'opencv plain']
        rates[name] = {c: {} for c in columns}
        for cond in CONDITIONS:
            data = views(board, cond, args.poses)
            for c in columns:
                if c == 'opencv plain':
                    hits = sum(opencv_plain(board, img, gt) for img, gt in data)
                else:
                    m = None if c == 'combined' else (c,)
                    hits = sum(ours(board, img, gt, m) for img, gt in data)
                rates[name][c][cond] = hits / len(data)
            print(f'{name:15s} {cond:7s} ' + '  '.join(
                f'{c} {rates[name][c][cond]:.0%}' for c in columns), flush=True)
    print('\n| board | detector | ' + ' | '.join(CONDITIONS) + ' |')
    print('|---|---|' + '---|' * len(CONDITIONS))
    for name, by in rates.items():
        for c, r in by.items():
            print(f'| {name} | {c} | ' + ' | '.join(f'{100 * r[k]:.0f} %' for k in CONDITIONS)
                  + ' |')
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        'rates': rates, 'poses': args.poses, 'seconds': round(time.perf_counter() - t0, 1),
        'found': 'ok and every point within 1 px of the ground truth',
        'opencv': cv2.__version__}, indent=1, sort_keys=True) + '\n')


if __name__ == '__main__':
    main()
