"""Calibration boards: object points, the ray-cast renderer, detectors against ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from board_helpers import add_noise, blur, to_rgb, to_uint8, to_uint16, uneven_lighting

from stereofas_ros.calibration import boards as B
from stereofas_ros.camera import CameraModel, Extrinsics, Intrinsics, default_rig_dir, load_rig
from stereofas_ros.errors import CalibrationError

RIG = load_rig(default_rig_dir())
RING = B.CircleGridBoard(9, 6, 0.03, ring=True)  # the paper's ring board
DISCS = B.CircleGridBoard(9, 6, 0.03)
ACIRCLES = B.CircleGridBoard(7, 8, 0.017, asymmetric=True)
CHESS = B.ChessboardBoard(11, 8, 0.02)
CHARUCO = B.CharucoBoard(10, 8, 0.022, 0.015)


# ----------------------------------------------------------------------- object points

def test_circle_grid_object_points():
    p = DISCS.object_points()
    assert p.dtype == np.float32 and p.shape == (54, 3)
    assert np.all(p[:, 2] == 0)
    # row by row, cols along x: OpenCV's order
    np.testing.assert_allclose(p[:3, :2], [[0, 0], [0.03, 0], [0.06, 0]], atol=1e-7)
    np.testing.assert_allclose(p[9, :2], [0, 0.03], atol=1e-7)
    np.testing.assert_allclose(p[-1, :2], [0.24, 0.15], atol=1e-7)
    d = np.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=2)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(axis=1), 0.03, rtol=1e-6)


def test_asymmetric_grid_object_points():
    b = B.CircleGridBoard(4, 11, 0.02, asymmetric=True)
    p = b.object_points()
    assert p.shape == (44, 3)
    # OpenCV's sample: ((2 j + i % 2) s, i s)
    i, j = 3, 2
    np.testing.assert_allclose(p[i * 4 + j, :2], [(2 * j + i % 2) * 0.02, i * 0.02], atol=1e-7)
    d = np.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=2)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(axis=1), 0.02 * np.sqrt(2), rtol=1e-6)
    assert b.pitch == pytest.approx(0.02 * np.sqrt(2))


def test_chessboard_object_points():
    p = CHESS.object_points()
    assert p.dtype == np.float32 and p.shape == (88, 3)
    np.testing.assert_allclose(p[1, :2], [0.02, 0.0], atol=1e-7)
    np.testing.assert_allclose(p[11, :2], [0.0, 0.02], atol=1e-7)
    np.testing.assert_allclose(p[-1, :2], [0.2, 0.14], atol=1e-7)


def test_charuco_object_points():
    p = CHARUCO.object_points()
    assert p.dtype == np.float32 and p.shape == (9 * 7, 3)
    # the first inner corner is one square from the board's outer corner
    np.testing.assert_allclose(p[0, :2], [0.022, 0.022], atol=1e-7)
    np.testing.assert_allclose(p[1, :2], [0.044, 0.022], atol=1e-7)
    np.testing.assert_allclose(p[9, :2], [0.022, 0.044], atol=1e-7)


def test_make_board_and_validation():
    assert B.make_board('circles', 9, 6, 0.03) == B.CircleGridBoard(9, 6, 0.03)
    assert B.make_board('acircles', 4, 11, 0.02).asymmetric
    assert B.make_board('chessboard', 9, 6, 0.025) == B.ChessboardBoard(9, 6, 0.025)
    ch = B.make_board('charuco', 7, 5, 0.04)
    assert isinstance(ch, B.CharucoBoard) and ch.marker_m == pytest.approx(0.028)
    with pytest.raises(CalibrationError, match='expected a board in'):
        B.make_board('checkers', 9, 6, 0.03)
    with pytest.raises(CalibrationError, match='radius'):
        B.CircleGridBoard(9, 6, 0.03, radius_m=0.02)
    with pytest.raises(CalibrationError, match='marker'):
        B.CharucoBoard(7, 5, 0.04, 0.05)
    with pytest.raises(CalibrationError, match='dictionary'):
        B.CharucoBoard(12, 9, 0.02, 0.015, '4X4_50')  # 54 markers > 50


# -------------------------------------------------------------------------------- render

def _pinhole(w: int = 640, h: int = 480, f: float = 520.0) -> CameraModel:
    return CameraModel(Intrinsics(f, f, (w - 1) / 2, (h - 1) / 2, w, h))


def test_render_is_exact_for_a_fronto_parallel_disc():
    """Sub-pixel shifts of the board move the rendered blobs' centroids by exactly as much."""
    cam = _pinhole()
    for shift in [(0.0, 0.0), (0.00031, 0.00017), (0.00047, -0.00071)]:
        T = Extrinsics.create(np.eye(3), [-0.12 + shift[0], -0.075 + shift[1], 0.5])
        img = B.render_board(DISCS, cam, T)
        gt = B.project_board(DISCS, cam, T)
        dark = 0.9 - img
        ys, xs = np.mgrid[0:480, 0:640]
        for u, v in gt[::7]:
            m = (xs - u) ** 2 + (ys - v) ** 2 < 14 ** 2
            c = np.array([(dark * m * xs).sum(), (dark * m * ys).sum()]) / (dark * m).sum()
            np.testing.assert_allclose(c, [u, v], atol=0.005)


def test_render_levels_and_background():
    cam = RIG.rgb
    T = Extrinsics.create(np.eye(3), [-0.1, -0.07, 0.5])
    img = B.render_board(CHESS, cam, T, ink=0.1, paper=0.8, background=0.3)
    assert img.dtype == np.float32 and img.shape == (480, 640)
    assert img[5, 5] == pytest.approx(0.3)  # outside the board
    vals = np.round(img, 3)
    assert np.count_nonzero(vals == 0.1) > 1000 and np.count_nonzero(vals == 0.8) > 1000
    assert 0.1 <= img.min() and img.max() <= 0.8 + 1e-6
    # the board behind the camera renders as background
    back = Extrinsics.create(np.eye(3), [-0.1, -0.07, -0.5])
    assert np.all(B.render_board(CHESS, cam, back, background=0.3) == np.float32(0.3))


def test_degradations():
    img = np.full((40, 60), 0.5, np.float32)
    lit = uneven_lighting(img, strength=0.6)
    assert lit.max() == pytest.approx(0.5, rel=1e-5) and lit.min() < 0.35
    assert to_uint16(np.array([0.0, 0.5, 1.0]), 1000).tolist() == [0, 500, 1000]
    assert to_uint8(np.array([0.0, 1.0])).tolist() == [0, 255]
    n = add_noise(img, 0.01, seed=1)
    assert abs(float(n.std()) - 0.01) < 0.002
    assert to_rgb(img).shape == (40, 60, 3)


# ------------------------------------------------------------------------------ poses

def test_board_pose_sequence_is_varied_and_visible():
    poses = B.board_pose_sequence(18, 0.5, 3, board=RING, camera=RIG.ir,
                                  others=[(RIG.rgb, RIG.T_rgb_from_ir)], max_tilt_deg=40)
    again = B.board_pose_sequence(18, 0.5, 3, board=RING, camera=RIG.ir,
                                  others=[(RIG.rgb, RIG.T_rgb_from_ir)], max_tilt_deg=40)
    assert [p.matrix.tolist() for p in poses] == [p.matrix.tolist() for p in again]
    tilts = B.views_tilt_deg(poses)
    assert np.all(tilts >= 15 - 1e-6) and np.all(tilts <= 40 + 1e-6)
    normals = np.array([p.R[:, 2] for p in poses])
    spread = np.degrees(np.arccos(np.clip(normals @ normals.T, -1, 1))).max()
    assert spread > 45
    centres = []
    for p in poses:
        for cam, T in ((RIG.ir, p), (RIG.rgb, RIG.T_rgb_from_ir.compose(p))):
            uv = B.project_board(RING, cam, T)
            assert uv[:, 0].min() > 0 and uv[:, 0].max() < cam.width - 1
            assert uv[:, 1].min() > 0 and uv[:, 1].max() < cam.height - 1
        centres.append(B.project_board(RING, RIG.ir, p).mean(axis=0))
    centres = np.array(centres)
    # the board centre visits the left, right, top and bottom of the image
    assert centres[:, 0].min() < 250 and centres[:, 0].max() > 390
    assert centres[:, 1].min() < 170 and centres[:, 1].max() > 230


# ------------------------------------------------------------------------- detection

def _degrade_rgb(img: np.ndarray, i: int) -> np.ndarray:
    return to_rgb(add_noise(blur(img, 0.8), 0.01, i))


def _degrade_ir(img: np.ndarray, i: int) -> np.ndarray:
    """Dim (10 bits of 16), unevenly lit 960 nm frame."""
    return to_uint16(add_noise(uneven_lighting(blur(img, 0.9), 0.6), 0.006, i), 1023)


def _errors(board, camera, degrade, n=8, seed=5, invert=False, **pose_kw):
    poses = B.board_pose_sequence(n, pose_kw.pop('distance', 0.5), seed, board=board,
                                  camera=camera, max_tilt_deg=40, **pose_kw)
    levels = {'ink': 0.9, 'paper': 0.1, 'background': 0.5} if invert else {}
    errs, counts = [], []
    for i, T in enumerate(poses):
        det = board.detect(degrade(B.render_board(board, camera, T, **levels), i))
        assert det.ok, det.reason
        assert det.points.dtype == np.float32 and det.points.shape == (len(det.ids), 2)
        gt = B.project_board(board, camera, T)[det.ids]
        np.testing.assert_array_equal(det.object_points, board.object_points()[det.ids])
        errs.append(np.linalg.norm(det.points - gt, axis=1).max())
        counts.append(len(det.ids))
    return np.array(errs), counts


@pytest.mark.parametrize('board', [RING, DISCS, ACIRCLES], ids=['ring', 'discs', 'acircles'])
@pytest.mark.parametrize('cam', ['ir', 'rgb'])
def test_circle_grids_found_at_ground_truth(board, cam):
    camera = RIG.ir if cam == 'ir' else RIG.rgb
    errs, counts = _errors(board, camera, _degrade_ir if cam == 'ir' else _degrade_rgb)
    assert counts == [board.cols * board.rows] * len(counts)
    assert errs.max() < 0.2, errs


@pytest.mark.parametrize('case', ['dark-on-light', 'light-on-dark', 'ir16', 'ir16-inverted'])
def test_ring_board_polarities_and_ir(case):
    degrade = _degrade_ir if case.startswith('ir16') else _degrade_rgb
    errs, _ = _errors(RING, RIG.ir, degrade, n=6, invert=case in ('light-on-dark',
                                                                  'ir16-inverted'))
    assert errs.max() < 0.2, errs


def test_eccentricity_correction_matters():
    """Without it a tilted ring's centroid is off the projected centre by more than 0.1 px."""
    raw = B.CircleGridBoard(9, 6, 0.03, ring=True, correct_bias=False)
    poses = B.board_pose_sequence(6, 0.5, 5, board=RING, camera=RIG.ir, max_tilt_deg=40)
    worst_raw = worst = 0.0
    for T in poses:
        img = B.render_board(RING, RIG.ir, T)
        gt = B.project_board(RING, RIG.ir, T)
        worst_raw = max(worst_raw, np.abs(raw.detect(img).points - gt).max())
        worst = max(worst, np.abs(RING.detect(img).points - gt).max())
    assert worst_raw > 0.1 and worst < 0.06, (worst_raw, worst)


@pytest.mark.parametrize('cam', ['ir', 'rgb'])
def test_chessboard_found_at_ground_truth(cam):
    camera = RIG.ir if cam == 'ir' else RIG.rgb
    errs, counts = _errors(CHESS, camera, _degrade_ir if cam == 'ir' else _degrade_rgb,
                           distance=0.45)
    assert counts == [88] * len(counts)
    assert errs.max() < 0.1, errs


@pytest.mark.parametrize('cam', ['ir', 'rgb'])
def test_charuco_found_at_ground_truth(cam):
    camera = RIG.ir if cam == 'ir' else RIG.rgb
    errs, counts = _errors(CHARUCO, camera, _degrade_ir if cam == 'ir' else _degrade_rgb,
                           distance=0.42)
    assert np.median(counts) >= 40 and min(counts) >= CHARUCO.min_corners
    assert errs.max() < 0.1, errs


def test_charuco_partial_view_is_a_view():
    T = B.board_pose_sequence(1, 0.4, 2, board=CHARUCO, camera=RIG.rgb, overhang=0.3,
                              regions=[(1, 1)])[0]
    det = CHARUCO.detect(_degrade_rgb(B.render_board(CHARUCO, RIG.rgb, T), 0))
    assert det.ok and CHARUCO.min_corners <= len(det.ids) < 63
    gt = B.project_board(CHARUCO, RIG.rgb, T)[det.ids]
    assert np.abs(det.points - gt).max() < 0.1


def test_not_found_has_a_reason():
    blank = np.full((480, 640), 200, np.uint8)
    for board in (RING, ACIRCLES, CHESS, CHARUCO):
        det = board.detect(blank)
        assert not det.ok and det.points is None
        assert det.reason.startswith('board not found'), det.reason
    # a few corners only: partial
    T = Extrinsics.create(np.eye(3), [-0.2, -0.17, 0.4])
    img = to_uint8(B.render_board(CHARUCO, RIG.rgb, T))
    img[:, 80:] = 200
    det = CHARUCO.detect(img)
    assert not det.ok and ('partial' in det.reason or 'not found' in det.reason)


def test_upright_labelling_for_symmetric_grids():
    """A half-turned symmetric board is labelled as seen (upright), never mirrored."""
    cam = RIG.rgb
    R = cv2.Rodrigues(np.array([[0.3], [0.2], [np.pi]]))[0]  # rolled by 180 deg, tilted
    T = Extrinsics.create(R, [0.12, 0.07, 0.55])
    gt = B.project_board(DISCS, cam, T)
    det = DISCS.detect(B.render_board(DISCS, cam, T))
    assert det.ok
    # the detector's point 0 is the board's last circle (the half-turn symmetry) ...
    np.testing.assert_allclose(det.points, gt[::-1], atol=0.1)
    # ... and its labelling is a proper (unmirrored) view
    H, _ = cv2.findHomography(DISCS.object_points()[:, :2], det.points)
    assert np.linalg.det(H[:2, :2]) > 0


def test_lattice_finder_labels_a_sheared_grid():
    """A view where a cell's short diagonal is shorter than its side (OpenCV's finders
    label it wrongly) is labelled by the lattice finder; extra blobs do not disturb it."""
    from stereofas_ros.calibration.boards.lattice import grid_lattice, lattice_grids
    from stereofas_ros.calibration.boards.ordering import canonical_order

    obj = DISCS.object_points()[:, :2].astype(np.float64)
    H = np.array([[500.0, 350.0, 100.0], [250.0, 700.0, 80.0], [0.8, 0.3, 1.0]])
    pts = cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)
    row, col = pts[1] - pts[0], pts[9] - pts[0]
    assert np.linalg.norm(col - row) < np.linalg.norm(col)  # the short diagonal
    rng = np.random.default_rng(0)
    extra = rng.uniform(pts.min(axis=0) - 60, pts.min(axis=0) - 20, (5, 2))
    centres = np.concatenate([rng.permutation(pts), extra]).astype(np.float32)
    grids = lattice_grids(centres, grid_lattice(obj, DISCS.spacing_m, False))
    labelled = [canonical_order(obj, g, DISCS._symmetries) for g in grids]
    labelled = [p for p in labelled if p is not None]
    assert len(labelled) == 1
    np.testing.assert_allclose(labelled[0], pts, atol=1e-3)


@pytest.mark.parametrize(('board', 'distance'), [(RING, 0.4), (RING, 0.55), (ACIRCLES, 0.4),
                                                 (ACIRCLES, 0.55), (CHARUCO, 0.5)],
                         ids=['ring-0.4', 'ring-0.55', 'acircles-0.4', 'acircles-0.55',
                              'charuco-0.5'])
def test_found_over_distances_on_the_anisotropic_ir(board, distance):
    """The IR camera's pixels are 5 % taller than wide: found nearer and farther too (the
    ChArUco board's 15 mm markers are ~1.5 px a cell beyond 0.5 m: see
    bench/bench_detect.py for the rates)."""
    errs, counts = _errors(board, RIG.ir, _degrade_ir, n=4, seed=11, distance=distance)
    if board is CHARUCO:
        assert min(counts) >= CHARUCO.min_corners and errs.max() < 0.1, (counts, errs)
    else:
        assert counts == [board.cols * board.rows] * len(counts)
        assert errs.max() < 0.2, errs
