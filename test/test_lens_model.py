"""The distortion model chosen by the data (issue 12): k1, k2 first, p1, p2 and k3 only when
the leave-one-view-out error drops and the views can determine them; a forced model; the
per-parameter standard deviations and the warning on an undetermined one.

Few views: 4 rendered views of a 6x6 disc grid at 320x240 (the issue's real set: five terms
from four views are not determined). Model choice with many views: ground-truth projections
of a chessboard's corners plus 0.03 px noise through a plain radial lens and through a
strong lens with tangential and k3 terms.
"""

from __future__ import annotations

import numpy as np
import pytest
from board_helpers import add_noise, blur, to_uint8

from stereofas_ros.calibration import (
    UNCERTAIN_FRACTION,
    CalibrationResults,
    Detection,
    LensModel,
    calibrate_mono,
    render_report,
    summary_dict,
)
from stereofas_ros.calibration import boards as B
from stereofas_ros.camera import CameraModel, Distortion, DistortionModel, Intrinsics
from stereofas_ros.errors import CalibrationError

DISCS = B.CircleGridBoard(6, 6, 0.025)
CHESS = B.ChessboardBoard(9, 6, 0.03)


def camera(coeffs, w=640, h=480, f=450.0) -> CameraModel:
    intr = Intrinsics(f, f * 1.002, (w - 1) / 2 + 4.0, (h - 1) / 2 - 3.0, w, h)
    return CameraModel(intr, Distortion(DistortionModel.PLUMB_BOB, tuple(coeffs)), name='cam')


def projected(board, cam: CameraModel, n: int, seed: int = 3, noise_px: float = 0.03
              ) -> list[Detection]:
    """Detections at the ground-truth projections of ``n`` varied poses, plus noise."""
    rng = np.random.default_rng(seed)
    poses = B.board_pose_sequence(n, 0.45, seed, board=board, camera=cam, max_tilt_deg=40)
    obj = board.object_points()
    out = []
    for T in poses:
        pts = B.project_board(board, cam, T) + rng.normal(0, noise_px, (len(obj), 2))
        out.append(Detection(True, pts.astype(np.float32), obj, np.arange(len(obj)), '',
                             (cam.width, cam.height)))
    return out


@pytest.fixture(scope='module')
def four_views():
    cam = camera((-0.15, 0.08, 0.0, 0.0, 0.0), 320, 240, 300.0)
    poses = B.board_pose_sequence(4, 0.3, 7, board=DISCS, camera=cam, max_tilt_deg=40)
    dets = [DISCS.detect(to_uint8(add_noise(blur(B.render_board(DISCS, cam, T), 0.8), 0.01, i)))
            for i, T in enumerate(poses)]
    assert all(d.ok for d in dets), [d.reason for d in dets]
    return cam, dets


def test_few_views_leave_out_what_they_cannot_determine(four_views):
    cam, dets = four_views
    m = calibrate_mono(dets, name='cam')
    assert not m.model.forced
    assert 'k3' not in m.model.model.terms and m.camera.distortion.coeffs[4] == 0.0
    assert m.model.model is LensModel.K1K2  # 4 views: no tangential terms either
    assert set(m.model.unobservable) == {'p1, p2', 'k3'}
    assert 'k3 not determined: 4 views, k3 needs at least 8' in m.model.reason
    assert abs(m.camera.intrinsics.fx / cam.intrinsics.fx - 1) < 0.01
    assert abs(m.camera.intrinsics.fy / cam.intrinsics.fy - 1) < 0.01
    assert set(m.std) == {'fx', 'fy', 'cx', 'cy', 'k1', 'k2'}
    assert all(v > 0 for v in m.std.values())


def test_forced_full_model_on_few_views_warns(four_views):
    _, dets = four_views
    m = calibrate_mono(dets, name='cam', model='full')
    assert m.model.forced and m.model.model is LensModel.FULL
    assert m.camera.distortion.coeffs[4] != 0.0
    assert set(m.std) == {'fx', 'fy', 'cx', 'cy', 'k1', 'k2', 'p1', 'p2', 'k3'}
    k3, s = m.camera.distortion.coeffs[4], m.std['k3']
    uncertain = [w.split(' ', 1)[0] for w in m.warnings]
    assert ('k3' in uncertain) == (s > UNCERTAIN_FRACTION * abs(k3)), m.warnings
    assert 'k3' in uncertain  # four views of 36 points cannot pin k3
    summary = summary_dict(CalibrationResults({'cam': m}))['cam']
    assert summary['model']['chosen'] == 'full' and summary['model']['forced'] is True
    assert summary['std']['k3'] == pytest.approx(s, rel=1e-3)
    assert any(w.startswith('k3 = ') for w in summary['warnings'])


def test_a_plain_radial_lens_keeps_k1k2():
    cam = camera((-0.2, 0.06, 0.0, 0.0, 0.0))
    m = calibrate_mono(projected(CHESS, cam, 12), name='cam')
    assert m.model.model is LensModel.K1K2, m.model.reason
    assert set(m.model.held_out_px) == {'k1k2', 'k1k2p', 'full'}
    assert abs(m.camera.intrinsics.fx / cam.intrinsics.fx - 1) < 0.002


def test_a_lens_with_tangential_and_k3_terms_gets_them():
    cam = camera((-0.3, 0.12, 0.0015, -0.001, -0.03))
    m = calibrate_mono(projected(CHESS, cam, 12), name='cam')
    assert m.model.model is LensModel.FULL, m.model.reason
    held = m.model.held_out_px
    assert held['full'] < 0.98 * held['k1k2p'] < 0.98 * 0.98 * held['k1k2']
    k = m.camera.distortion.coeffs
    assert abs(k[2] - 0.0015) < 2e-4 and abs(k[3] + 0.001) < 2e-4
    assert abs(m.camera.intrinsics.fx / cam.intrinsics.fx - 1) < 0.002
    assert 'full chosen by the leave-one-view-out error' in m.model.reason


@pytest.mark.parametrize('model, n', [('k1k2', 5), ('k1k2p', 5), ('full', 5), ('rational', 8)])
def test_forced_models(model, n):
    cam = camera((-0.3, 0.12, 0.0015, -0.001, -0.03))
    m = calibrate_mono(projected(CHESS, cam, 8), name='cam', model=model)
    assert m.model.forced and m.model.model.value == model
    coeffs = m.camera.distortion.coeffs
    assert len(coeffs) == n
    free = set(LensModel(model).terms)
    for k, name in enumerate(('k1', 'k2', 'p1', 'p2', 'k3', 'k4', 'k5', 'k6')[:n]):
        assert (coeffs[k] != 0.0) == (name in free), (name, coeffs)
    assert (m.camera.distortion.model is DistortionModel.RATIONAL_POLYNOMIAL) == (n == 8)
    assert set(m.std) == {'fx', 'fy', 'cx', 'cy', *free}
    assert render_report([m]).shape[2] == 3


def test_unknown_model_is_refused():
    cam = camera((0, 0, 0, 0, 0))
    with pytest.raises(CalibrationError, match='expected a distortion model in'):
        calibrate_mono(projected(CHESS, cam, 5), name='cam', model='fisheye')
