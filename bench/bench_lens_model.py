"""The distortion model chosen by the held-out error on rendered view sets of known truth.

    python bench/bench_lens_model.py

For each set: the model ``calibrate_mono`` chooses, the leave-one-view-out error of each model
it tried, the focal error and the largest difference over the image between the truth and
the calibrated model (px), beside the forced 5-term model (``full``). The sets (rendered,
degraded with blur 0.8 px and 1 % noise, detected):

- ``4 views 6x6 discs 320x240``: the issue's real set (f = 300 px, k1 = -0.15, k2 = 0.08);
- ``12 views chessboard, radial lens``: 640x480, f = 450 px, k1 = -0.2, k2 = 0.06;
- ``12 views chessboard, strong lens``: k1 = -0.3, k2 = 0.12, p1 = 0.0015, p2 = -0.001,
  k3 = -0.03;
- ``paper RGB, 20 views ring board`` / ``paper IR, 12 views ring board``: the default rig's
  cameras (RGB: the paper's distortion; IR: none), the ring board of test_calibrate.py.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))
sys.path.insert(0, str(ROOT))

from board_helpers import add_noise, blur, to_uint8, to_uint16, uneven_lighting  # noqa: E402

from stereofas_ros.calibration import boards as B  # noqa: E402
from stereofas_ros.calibration import calibrate_mono  # noqa: E402
from stereofas_ros.camera import (  # noqa: E402
    CameraModel,
    Distortion,
    DistortionModel,
    Intrinsics,
    default_rig_dir,
    load_rig,
)


def camera(coeffs, w=640, h=480, f=450.0) -> CameraModel:
    intr = Intrinsics(f, f * 1.002, (w - 1) / 2 + 4.0, (h - 1) / 2 - 3.0, w, h)
    return CameraModel(intr, Distortion(DistortionModel.PLUMB_BOB, tuple(coeffs)), name='cam')


def difference_px(true: CameraModel, est: CameraModel) -> float:
    u, v = np.meshgrid(np.linspace(0, true.width - 1, 33), np.linspace(0, true.height - 1, 25))
    px = np.stack([u, v], -1)
    return float(np.linalg.norm(est.project(true.unproject(px, 1.0)) - px, axis=-1).max())


def views(board, cam: CameraModel, n: int, dist: float, seed: int, ir: bool = False):
    poses = B.board_pose_sequence(n, dist, seed, board=board, camera=cam, max_tilt_deg=40)
    out = []
    for i, T in enumerate(poses):
        img = B.render_board(board, cam, T)
        if ir:
            out.append(board.detect(to_uint16(add_noise(uneven_lighting(blur(img, 0.9), 0.6),
                                                        0.006, i), 1023)))
        else:
            out.append(board.detect(to_uint8(add_noise(blur(img, 0.8), 0.01, i))))
    return out


def main() -> None:
    rig = load_rig(default_rig_dir())
    ring = B.CircleGridBoard(9, 6, 0.03, ring=True)
    chess = B.ChessboardBoard(9, 6, 0.03)
    discs = B.CircleGridBoard(6, 6, 0.025)
    strong = camera((-0.3, 0.12, 0.0015, -0.001, -0.03))
    sets = {
        '4 views 6x6 discs 320x240': (camera((-0.15, 0.08, 0, 0, 0), 320, 240, 300.0),
                                      discs, 4, 0.3, 7, False),
        '12 views chessboard, radial lens': (camera((-0.2, 0.06, 0, 0, 0)), chess, 12, 0.45,
                                             3, False),
        '12 views chessboard, strong lens': (strong, chess, 12, 0.45, 3, False),
        'paper RGB, 20 views ring board': (rig.rgb, ring, 20, 0.5, 0, False),
        'paper IR, 12 views ring board': (rig.ir, ring, 12, 0.5, 0, True),
    }
    print('| view set | chosen | held-out k1k2 / k1k2p / full (px) | fx error | model'
          ' difference | forced full: fx error, difference |')
    print('|---|---|---|---|---|---|')
    for name, (cam, board, n, dist, seed, ir) in sets.items():
        dets = views(board, cam, n, dist, seed, ir)
        auto = calibrate_mono(dets, name='cam')
        full = calibrate_mono(dets, name='cam', model='full')
        held = ' / '.join(f'{auto.model.held_out_px[k]:.4f}' if k in auto.model.held_out_px
                          else '-' for k in ('k1k2', 'k1k2p', 'full'))
        fx = cam.intrinsics.fx

        def fx_err(m) -> str:
            return f'{100 * (m.camera.intrinsics.fx / fx - 1):+.2f} %'  # noqa: B023

        print(f'| {name} ({sum(d.ok for d in dets)} found) | {auto.model.model.value} |'
              f' {held} | {fx_err(auto)} | {difference_px(cam, auto.camera):.2f} px |'
              f' {fx_err(full)}, {difference_px(cam, full.camera):.2f} px |', flush=True)


if __name__ == '__main__':
    main()
