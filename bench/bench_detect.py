"""Board detection rate on the paper's rig: our detectors against OpenCV's plain ones.

    python bench/bench_detect.py [--label after] [--tree PATH] [--poses 20]
                                 [--out bench/results/detect.json]

For each board of test/test_boards.py (the paper's 9x6 ring board, 9x6 discs, 7x8 asymmetric
circles, an 11x8 chessboard, a 10x8 ChArUco board), each camera of the default rig (IR
640x400, fy/fx = 1.05; RGB 640x480) and each distance (0.35, 0.5, 0.7 m), ``--poses`` poses
of ``board_pose_sequence`` (tilts 15-40 deg, the tests' seed) are rendered and degraded as
the tests do (RGB: blur 0.8 px, 1 % noise; IR: blur 0.9 px, uneven lighting, 0.6 % noise,
10 bits of 16). A view counts as found when the detector says ok and every point it returns
is within 1 px of its ground truth (ChArUco: at least 8 corners, by id; OpenCV's grids:
each point within 1 px of some ground-truth point, since its labelling differs).

``--tree`` imports ``stereofas_ros`` from another checkout (e.g. a worktree of the commit
before a change) and stores its rates under ``--label``; OpenCV's plain detectors
(``findCirclesGrid`` with its default blob detector, ``findChessboardCorners`` with its
default flags, ``cv2.aruco.CharucoDetector`` with default parameters) are measured in every
run, under 'opencv'. The JSON file collects the labels of several runs.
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
DISTANCES = (0.35, 0.5, 0.7)


def _args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--label', default='after')
    ap.add_argument('--tree', type=Path, default=ROOT, help='checkout to import from')
    ap.add_argument('--poses', type=int, default=20)
    ap.add_argument('--out', type=Path, default=ROOT / 'bench' / 'results' / 'detect.json')
    return ap.parse_args()


ARGS = _args()
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ARGS.tree.resolve()))

from board_helpers import add_noise, blur, to_rgb, to_uint16, uneven_lighting  # noqa: E402

from stereofas_ros.calibration import boards as B  # noqa: E402
from stereofas_ros.camera import default_rig_dir, load_rig  # noqa: E402

RIG = load_rig(ROOT / 'config' / 'rig') if (ROOT / 'config' / 'rig').is_dir() else load_rig(
    default_rig_dir())
BOARDS = {
    'ring': B.CircleGridBoard(9, 6, 0.03, ring=True),
    'discs': B.CircleGridBoard(9, 6, 0.03),
    'acircles': B.CircleGridBoard(7, 8, 0.017, asymmetric=True),
    'chessboard': B.ChessboardBoard(11, 8, 0.02),
    'charuco': B.CharucoBoard(10, 8, 0.022, 0.015),
}


def degrade(img: np.ndarray, cam: str, i: int) -> np.ndarray:
    if cam == 'ir':
        return to_uint16(add_noise(uneven_lighting(blur(img, 0.9), 0.6), 0.006, i), 1023)
    return to_rgb(add_noise(blur(img, 0.8), 0.01, i))


def ours(board, image: np.ndarray, gt: np.ndarray) -> bool:
    det = board.detect(image)
    if not det.ok:
        return False
    return bool(np.linalg.norm(det.points - gt[det.ids], axis=1).max() < 1.0)


def opencv(kind: str, board, image: np.ndarray, gt: np.ndarray) -> bool:
    g = B.to_gray_u8(image)
    if kind == 'charuco':
        det = cv2.aruco.CharucoDetector(board.cv_board)
        corners, ids, _, _ = det.detectBoard(g)
        if ids is None or len(ids) < board.min_corners:
            return False
        err = np.linalg.norm(corners.reshape(-1, 2) - gt[ids.reshape(-1)], axis=1)
        return bool(err.max() < 1.0)
    if kind == 'chessboard':
        ok, pts = cv2.findChessboardCorners(g, board.pattern_size)
    else:
        flags = cv2.CALIB_CB_ASYMMETRIC_GRID if board.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
        ok, pts = cv2.findCirclesGrid(g, board.pattern_size, flags=flags)  # 3rd: centers
    if not ok or pts is None:
        return False
    d = np.linalg.norm(pts.reshape(-1, 1, 2) - gt[None, :, :], axis=2)
    return bool(d.min(axis=1).max() < 1.0 and len(set(d.argmin(axis=1).tolist())) == len(gt))


def main() -> None:
    rates: dict[str, dict[str, float]] = {ARGS.label: {}, 'opencv': {}}
    t0 = time.perf_counter()
    for kind, board in BOARDS.items():
        for cam in ('ir', 'rgb'):
            camera = RIG.ir if cam == 'ir' else RIG.rgb
            for dist in DISTANCES:
                poses = B.board_pose_sequence(ARGS.poses, dist, 5, board=board, camera=camera,
                                              max_tilt_deg=40)
                n_ours = n_cv = 0
                for i, T in enumerate(poses):
                    img = degrade(B.render_board(board, camera, T), cam, i)
                    gt = B.project_board(board, camera, T)
                    n_ours += ours(board, img, gt)
                    n_cv += opencv(kind, board, img, gt)
                key = f'{kind}/{cam}/{dist:g}'
                rates[ARGS.label][key] = n_ours / len(poses)
                rates['opencv'][key] = n_cv / len(poses)
                print(f'{key:22s} {ARGS.label} {n_ours:2d}/{len(poses)}'
                      f'  opencv {n_cv:2d}/{len(poses)}', flush=True)
    ARGS.out.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(ARGS.out.read_text()) if ARGS.out.exists() else {}
    data.setdefault('rates', {}).update(rates)
    data.setdefault('seconds', {})[ARGS.label] = round(time.perf_counter() - t0, 1)
    data['setup'] = {'poses': ARGS.poses, 'distances_m': list(DISTANCES), 'seed': 5,
                     'max_tilt_deg': 40, 'rig': 'config/rig (the paper calibration)',
                     'found': 'ok and every point within 1 px of the ground truth',
                     'opencv': cv2.__version__}
    ARGS.out.write_text(json.dumps(data, indent=1, sort_keys=True) + '\n')


if __name__ == '__main__':
    main()
