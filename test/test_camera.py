"""Camera model (pinhole + Brown distortion) and extrinsics: round trips and OpenCV parity."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from stereofas_ros.camera import (
    CameraModel,
    Distortion,
    DistortionModel,
    Extrinsics,
    Intrinsics,
    distort_normalized,
    paper_order_to_opencv,
    undistort_normalized,
)
from stereofas_ros.errors import CalibrationError

# ---------------------------------------------------------------------------- helpers

finite = {'allow_nan': False, 'allow_infinity': False}


@st.composite
def intrinsics(draw) -> Intrinsics:
    width = draw(st.integers(160, 1600))
    height = draw(st.integers(120, 1200))
    fx = draw(st.floats(200.0, 2000.0, **finite))
    fy = draw(st.floats(200.0, 2000.0, **finite))
    cx = draw(st.floats(0.0, width - 1.0, **finite))
    cy = draw(st.floats(0.0, height - 1.0, **finite))
    return Intrinsics(fx, fy, cx, cy, width, height)


@st.composite
def plumb_bob(draw) -> Distortion:
    k1 = draw(st.floats(-0.3, 0.3, **finite))
    k2 = draw(st.floats(-0.3, 0.3, **finite))
    p1 = draw(st.floats(-0.01, 0.01, **finite))
    p2 = draw(st.floats(-0.01, 0.01, **finite))
    k3 = draw(st.floats(-0.1, 0.1, **finite))
    return Distortion.create('plumb_bob', (k1, k2, p1, p2, k3))


def distorted_radius_of_image(intr: Intrinsics) -> float:
    """Largest distorted normalised radius of the image (its farthest corner, half a pixel
    beyond the outer pixel centres)."""
    xs = np.array([-0.5 - intr.cx, intr.width - 0.5 - intr.cx]) / intr.fx
    ys = np.array([-0.5 - intr.cy, intr.height - 0.5 - intr.cy]) / intr.fy
    return float(np.sqrt(np.max(xs ** 2) + np.max(ys ** 2)))


def jacobian_det(xy: np.ndarray, dist: Distortion) -> np.ndarray:
    """det of the 2x2 Jacobian of distort_normalized (central differences)."""
    h = 1e-6
    dx = (distort_normalized(xy + [h, 0.0], dist) - distort_normalized(xy - [h, 0.0], dist))
    dy = (distort_normalized(xy + [0.0, h], dist) - distort_normalized(xy - [0.0, h], dist))
    dx, dy = dx / (2 * h), dy / (2 * h)
    return dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]


def invertible_radius(dist: Distortion, rd_max: float) -> float | None:
    """The undistorted radius R whose image covers ``rd_max`` (with 5 % margin), if the
    distortion is a well-conditioned bijection over the image: the radial map
    r -> r (1 + k1 r^2 + k2 r^4 + k3 r^6) is monotonic (slope > 0.2) for r up to both R and
    1.05 rd_max (so also at the distorted coordinates, where an iterative inverse starts) and
    the full 2D Jacobian (tangential terms included) has det > 0.1 there. None if not."""
    k1, k2, _, _, k3 = dist.coeffs
    r = np.linspace(0.0, 4.0 * rd_max + 0.5, 20001)
    r2 = r * r
    g = r * (1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2)
    slope = 1.0 + 3.0 * k1 * r2 + 5.0 * k2 * r2 * r2 + 7.0 * k3 * r2 * r2 * r2
    reach = np.flatnonzero(g >= 1.05 * rd_max)
    if reach.size == 0:
        return None
    big_r = float(r[int(reach[0])])
    checked = max(big_r, 1.05 * rd_max)
    if np.min(slope[r <= checked]) <= 0.2:
        return None
    rho, th = np.meshgrid(np.linspace(0.0, checked, 40), np.linspace(0.0, 2 * np.pi, 72))
    xy = np.stack([rho * np.cos(th), rho * np.sin(th)], axis=-1)
    if np.min(jacobian_det(xy, dist)) <= 0.1:
        return None
    return big_r


def pixels_in(intr: Intrinsics, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.uniform(-0.5, intr.width - 0.5, n)
    v = rng.uniform(-0.5, intr.height - 0.5, n)
    corners = [[-0.5, -0.5], [intr.width - 0.5, -0.5], [-0.5, intr.height - 0.5],
               [intr.width - 0.5, intr.height - 0.5], [intr.cx, intr.cy]]
    return np.concatenate([np.stack([u, v], axis=-1), np.asarray(corners)])


# Found by hypothesis: a wide view (r_d up to 1.64) with a radial map that is monotonic over
# the whole image (slope >= 0.5 up to r = 1.73), on which an undamped Newton iteration started
# at the distorted coordinates falls into a 2-cycle (r = 1.72 <-> 0.03) near the corners.
WIDE_INTR = Intrinsics(200.0, 200.0, 0.0, 0.0, 160, 288)
WIDE_DIST = Distortion.create('plumb_bob', (0.0, 0.25, 0.0, 0.0, -0.0625))

# Found by hypothesis: an asymmetric view (cx = 66 of 527 px) whose radial map folds back
# beyond r = 2.15; a point left of the image distorts to r_d = 2.12, where a Newton iteration
# started at the distorted coordinates overshot through the centre onto the folded branch.
FOLD_INTR = Intrinsics(236.0, 546.0, 66.0, 0.0, 527, 227)
FOLD_DIST = Distortion.create('plumb_bob', (0.25, 0.234375, 0.0078125, 0.0, -0.04296875))

ROUND_TRIP = settings(max_examples=150, deadline=None,
                      suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])


# --------------------------------------------------------------------- round trips

@ROUND_TRIP
@given(intr=intrinsics(), dist=plumb_bob(), seed=st.integers(0, 2 ** 32 - 1),
       z=st.floats(0.05, 20.0, **finite))
@example(intr=WIDE_INTR, dist=WIDE_DIST, seed=0, z=1.0)
def test_project_unproject_pixel_round_trip(intr, dist, seed, z):
    assume(invertible_radius(dist, distorted_radius_of_image(intr)) is not None)
    cam = CameraModel(intr, dist)
    px = pixels_in(intr, 200, seed)
    pts = cam.unproject(px, z)
    np.testing.assert_allclose(pts[..., 2], z, rtol=0, atol=0)
    back = cam.project(pts)
    np.testing.assert_allclose(back, px, rtol=0, atol=1e-6)


@ROUND_TRIP
@given(intr=intrinsics(), dist=plumb_bob(), seed=st.integers(0, 2 ** 32 - 1))
@example(intr=WIDE_INTR, dist=WIDE_DIST, seed=0)
@example(intr=FOLD_INTR, dist=FOLD_DIST, seed=1)
def test_unproject_project_point_round_trip(intr, dist, seed):
    big_r = invertible_radius(dist, distorted_radius_of_image(intr))
    assume(big_r is not None)
    cam = CameraModel(intr, dist)
    rng = np.random.default_rng(seed)
    n = 200
    rho = big_r * np.sqrt(rng.uniform(0.0, 1.0, n))
    th = rng.uniform(0.0, 2 * np.pi, n)
    z = rng.uniform(0.05, 20.0, n)
    pts = np.stack([rho * np.cos(th) * z, rho * np.sin(th) * z, z], axis=-1)
    back = cam.unproject(cam.project(pts), z)
    err = np.linalg.norm(back - pts, axis=-1) / np.linalg.norm(pts, axis=-1)
    assert float(err.max()) < 1e-9


@ROUND_TRIP
@given(intr=intrinsics(), dist=plumb_bob(), seed=st.integers(0, 2 ** 32 - 1))
@example(intr=WIDE_INTR, dist=WIDE_DIST, seed=0)
def test_distort_undistort_normalized_round_trip(intr, dist, seed):
    rd_max = distorted_radius_of_image(intr)
    big_r = invertible_radius(dist, rd_max)
    assume(big_r is not None)
    rng = np.random.default_rng(seed)

    def disc(radius: float) -> np.ndarray:
        rho = radius * np.sqrt(rng.uniform(0.0, 1.0, 300))
        th = rng.uniform(0.0, 2 * np.pi, 300)
        return np.stack([rho * np.cos(th), rho * np.sin(th)], axis=-1)

    xy_d = disc(rd_max)  # distorted coordinates of the image
    np.testing.assert_allclose(
        distort_normalized(undistort_normalized(xy_d, dist), dist), xy_d, rtol=0, atol=1e-11
    )
    xy = disc(big_r)  # undistorted coordinates that the image sees
    np.testing.assert_allclose(
        undistort_normalized(distort_normalized(xy, dist), dist), xy, rtol=0, atol=1e-10
    )


def test_undistort_converges_where_undamped_newton_cycles():
    # The WIDE_* case above, one point: the radial map is strictly increasing on [0, 1.78]
    # and the point's undistorted radius is 1.253, its distorted one 1.722.
    assert invertible_radius(WIDE_DIST, distorted_radius_of_image(WIDE_INTR)) is not None
    xy = np.array([[-1.2528163, 0.02699069]])
    xy_d = distort_normalized(xy, WIDE_DIST)
    assert np.linalg.norm(xy_d) == pytest.approx(1.7223, abs=1e-4)
    np.testing.assert_allclose(undistort_normalized(xy_d, WIDE_DIST), xy, rtol=0, atol=1e-10)


def test_distortion_actually_moves_points():
    # Guards the round trips above against a distortion that is silently ignored.
    dist = Distortion.create('plumb_bob', (-0.2, 0.05, 0.001, -0.002, 0.01))
    xy = np.array([[0.4, -0.3]])
    moved = distort_normalized(xy, dist)
    assert np.linalg.norm(moved - xy) > 1e-2
    r2 = 0.25
    radial = 1 - 0.2 * r2 + 0.05 * r2 ** 2 + 0.01 * r2 ** 3
    expected_x = 0.4 * radial + 2 * 0.001 * 0.4 * -0.3 + -0.002 * (r2 + 2 * 0.16)
    expected_y = -0.3 * radial + 0.001 * (r2 + 2 * 0.09) + 2 * -0.002 * 0.4 * -0.3
    np.testing.assert_allclose(moved[0], [expected_x, expected_y], rtol=0, atol=1e-15)


# ------------------------------------------------------------------ OpenCV parity

OPENCV_CASES = {
    'plumb_bob': Distortion.create('plumb_bob', (-0.21, 0.08, 0.0012, -0.0009, -0.015)),
    'rational_polynomial': Distortion.create(
        'rational_polynomial', (0.35, -0.12, 0.0008, -0.0011, 0.02, 0.62, -0.05, 0.04)
    ),
    'paper_rgb': Distortion.create('plumb_bob', (0.0595024, -0.0776618, -0.000618483, 0.0,
                                                 6.60556e-5)),
}


def opencv_camera(dist: Distortion) -> CameraModel:
    return CameraModel(Intrinsics(612.5, 608.25, 322.7, 236.1, 640, 480), dist)


def _cv_undistort(px: np.ndarray, K: np.ndarray, D: np.ndarray) -> np.ndarray:
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 2000, 1e-14)
    src = px.reshape(-1, 1, 2)
    if hasattr(cv2, 'undistortPointsIter'):  # OpenCV 4
        out = cv2.undistortPointsIter(src, K, D, R=None, P=None, criteria=crit)
    else:  # OpenCV 5 merged it into undistortPoints
        out = cv2.undistortPoints(src, K, D, R=None, P=None, criteria=crit)
    return out.reshape(-1, 2)


@pytest.mark.parametrize('case', sorted(OPENCV_CASES))
def test_project_matches_opencv(case):
    cam = opencv_camera(OPENCV_CASES[case])
    rng = np.random.default_rng(3)
    z = rng.uniform(0.2, 5.0, 500)
    xy = rng.uniform(-0.55, 0.55, (500, 2))
    pts = np.concatenate([xy * z[:, None], z[:, None]], axis=1)
    ours = cam.project(pts)
    theirs, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K,
                                  cam.distortion.array)
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), rtol=0, atol=1e-6)


@pytest.mark.parametrize('case', sorted(OPENCV_CASES))
def test_undistort_pixels_matches_opencv(case):
    cam = opencv_camera(OPENCV_CASES[case])
    px = pixels_in(cam.intrinsics, 500, 4)
    ours = cam.undistort_pixels(px)
    theirs = _cv_undistort(px, cam.K, cam.distortion.array)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)
    # and the distortion matters here (the comparison is not trivially between identities)
    naive = (px - [cam.intrinsics.cx, cam.intrinsics.cy]) / [cam.intrinsics.fx,
                                                             cam.intrinsics.fy]
    assert float(np.abs(ours - naive).max()) > 1e-3


def test_project_behind_camera_is_nan():
    cam = opencv_camera(OPENCV_CASES['plumb_bob'])
    out = cam.project(np.array([[0.1, 0.1, -1.0], [0.1, 0.1, 0.0], [0.0, 0.0, 1.0]]))
    assert np.isnan(out[:2]).all()
    np.testing.assert_allclose(out[2], [322.7, 236.1])


def test_pixel_rays_match_undistort_pixels():
    cam = opencv_camera(OPENCV_CASES['plumb_bob'])
    rays = cam.pixel_rays()
    assert rays.shape == (480, 640, 2)
    for v, u in [(0, 0), (479, 639), (100, 500), (240, 320)]:
        np.testing.assert_allclose(rays[v, u], cam.undistort_pixels(np.array([u, v])),
                                   atol=1e-12)


# ------------------------------------------------------------------------ scaling

def test_intrinsics_scaled_half_uses_pixel_centre_convention():
    full = Intrinsics(1120.0, 1118.0, 641.3, 398.7, 1280, 800)
    half = full.scaled(640, 400)
    assert (half.width, half.height) == (640, 400)
    assert half.fx == pytest.approx(560.0, abs=1e-12)
    assert half.fy == pytest.approx(559.0, abs=1e-12)
    assert half.cx == pytest.approx((641.3 + 0.5) * 0.5 - 0.5, abs=1e-12)
    assert half.cy == pytest.approx((398.7 + 0.5) * 0.5 - 0.5, abs=1e-12)
    # The centre of a symmetric sensor stays the centre of the binned image.
    centred = Intrinsics(1120.0, 1120.0, 639.5, 399.5, 1280, 800).scaled(640, 400)
    assert (centred.cx, centred.cy) == (319.5, 199.5)


def test_intrinsics_scaled_there_and_back_is_identity():
    full = Intrinsics(1120.0, 1118.0, 641.3, 398.7, 1280, 800)
    back = full.scaled(640, 400).scaled(1280, 800)
    assert (back.width, back.height) == (1280, 800)
    np.testing.assert_allclose([back.fx, back.fy, back.cx, back.cy],
                               [full.fx, full.fy, full.cx, full.cy], rtol=0, atol=1e-12)


def test_scaled_camera_sees_the_same_ray_at_the_binned_pixel():
    # A point seen at full-resolution pixel p is at (p + 0.5) / 2 - 0.5 after 2x2 binning.
    dist = OPENCV_CASES['plumb_bob']
    full = CameraModel(Intrinsics(1120.0, 1118.0, 641.3, 398.7, 1280, 800), dist)
    half = full.scaled(640, 400)
    pts = np.array([[0.1, -0.05, 0.8], [-0.2, 0.1, 0.6], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(half.project(pts), (full.project(pts) + 0.5) * 0.5 - 0.5,
                               atol=1e-9)


def test_camera_model_scaled_scales_P_consistently():
    intr = Intrinsics(1120.0, 1118.0, 641.3, 398.7, 1280, 800)
    tx = -1120.0 * 0.05  # a right camera of a stereo pair: P[0, 3] = -fx' * B
    p = [1100.0, 0.0, 640.2, tx, 0.0, 1100.0, 400.1, 0.0, 0.0, 0.0, 1.0, 0.0]
    cam = CameraModel(intr, OPENCV_CASES['plumb_bob'], projection=tuple(p))
    half = cam.scaled(640, 400)
    ph = half.P
    assert ph.shape == (3, 4)
    np.testing.assert_allclose(ph[0], [550.0, 0.0, (640.2 + 0.5) * 0.5 - 0.5, tx * 0.5])
    np.testing.assert_allclose(ph[1], [0.0, 550.0, (400.1 + 0.5) * 0.5 - 0.5, 0.0])
    np.testing.assert_allclose(ph[2], [0.0, 0.0, 1.0, 0.0])
    assert half.distortion == cam.distortion
    back = half.scaled(1280, 800)
    np.testing.assert_allclose(back.P, cam.P, atol=1e-12)
    # Without an explicit P, P follows K.
    plain = CameraModel(intr).scaled(640, 400)
    assert plain.projection is None
    np.testing.assert_allclose(plain.P[:, :3], plain.K)
    np.testing.assert_allclose(plain.P[:, 3], 0.0)
    # A P = [K | 0] stays [K' | 0].
    with_p = CameraModel(intr, projection=tuple(np.hstack([intr.K, np.zeros((3, 1))]).ravel()))
    np.testing.assert_allclose(with_p.scaled(640, 400).P[:, :3], intr.scaled(640, 400).K,
                               atol=1e-12)
    assert cam.scaled(1280, 800) is cam


# --------------------------------------------------------------------- extrinsics

def random_extrinsics(seed: int, parent: str = 'a', child: str = 'b') -> Extrinsics:
    rng = np.random.default_rng(seed)
    return Extrinsics.create(rng.uniform(-1.0, 1.0, 3), rng.uniform(-0.5, 0.5, 3),
                             parent=parent, child=child)


def test_extrinsics_inverse_composes_to_identity():
    ext = random_extrinsics(1, 'camera_rgb_optical_frame', 'camera_ir_optical_frame')
    inv = ext.inverse()
    assert (inv.parent, inv.child) == ('camera_ir_optical_frame', 'camera_rgb_optical_frame')
    for ident in (ext.compose(inv), inv.compose(ext)):
        np.testing.assert_allclose(ident.matrix, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(inv.matrix, np.linalg.inv(ext.matrix), atol=1e-12)
    assert ext.compose(inv).parent == ext.parent == ext.compose(inv).child
    inv.validate()


def test_extrinsics_compose_is_associative_and_checks_frames():
    a_b = random_extrinsics(2, 'a', 'b')
    b_c = random_extrinsics(3, 'b', 'c')
    c_d = random_extrinsics(4, 'c', 'd')
    left = a_b.compose(b_c).compose(c_d)
    right = a_b.compose(b_c.compose(c_d))
    np.testing.assert_allclose(left.matrix, right.matrix, atol=1e-12)
    assert (left.parent, left.child) == ('a', 'd') == (right.parent, right.child)
    np.testing.assert_allclose(left.matrix, a_b.matrix @ b_c.matrix @ c_d.matrix, atol=1e-12)
    with pytest.raises(CalibrationError, match='compose'):
        a_b.compose(c_d)
    with pytest.raises(CalibrationError):
        b_c.compose(a_b)


def test_extrinsics_apply_matches_matrix_form():
    ext = random_extrinsics(5)
    pts = np.random.default_rng(6).uniform(-2.0, 2.0, (7, 11, 3))
    homog = np.concatenate([pts, np.ones(pts.shape[:-1] + (1,))], axis=-1)
    expected = (homog @ ext.matrix.T)[..., :3]
    np.testing.assert_allclose(ext.apply(pts), expected, atol=1e-12)
    np.testing.assert_allclose(ext.apply(pts[0, 0]), ext.R @ pts[0, 0] + ext.t, atol=1e-12)
    np.testing.assert_allclose(ext.inverse().apply(ext.apply(pts)), pts, atol=1e-12)


def test_extrinsics_create_accepts_a_rodrigues_vector():
    ext = Extrinsics.create([0.0, 0.0, math.pi / 2], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(ext.R, [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
                               atol=1e-12)
    np.testing.assert_allclose(ext.t, [0.1, 0.2, 0.3])
    assert ext.rotation_angle_deg() == pytest.approx(90.0)
    rvec = np.array([0.3, -0.2, 0.1])
    np.testing.assert_allclose(Extrinsics.create(rvec, np.zeros(3)).R,
                               cv2.Rodrigues(rvec)[0], atol=1e-12)
    # a 3x3 matrix is taken as is
    r = cv2.Rodrigues(rvec)[0]
    assert Extrinsics.create(r, [0, 0, 0]).rotation == tuple(r.ravel())


@pytest.mark.parametrize('name, rotation', [
    ('scaled', 1.01 * np.eye(3)),
    ('reflection', np.diag([1.0, 1.0, -1.0])),
    ('nan', np.where(np.eye(3) > 0, np.nan, 0.0)),
    ('shear', np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])),
])
def test_extrinsics_reject_non_rotations(name, rotation):
    with pytest.raises(CalibrationError):
        Extrinsics.create(rotation, [0.0, 0.0, 0.0])
    with pytest.raises(CalibrationError):
        Extrinsics(tuple(rotation.ravel()), (0.0, 0.0, 0.0)).validate()


def test_extrinsics_reject_bad_translation_and_sizes():
    with pytest.raises(CalibrationError):
        Extrinsics.create(np.eye(3), [0.0, float('nan'), 0.0])
    with pytest.raises(CalibrationError):
        Extrinsics.create(np.eye(3), [0.0, 0.0])
    with pytest.raises(CalibrationError):
        Extrinsics.create(np.eye(4)[:2].ravel(), [0.0, 0.0, 0.0])


# --------------------------------------------------------------------- distortion

def test_distortion_create_pads_four_plumb_bob_coefficients():
    d = Distortion.create('plumb_bob', [0.1, -0.2, 0.003, 0.004])
    assert d.model is DistortionModel.PLUMB_BOB
    assert d.coeffs == (0.1, -0.2, 0.003, 0.004, 0.0)
    assert Distortion.create(DistortionModel.PLUMB_BOB, []).coeffs == (0.0,) * 5
    assert Distortion.create('rational_polynomial', []).coeffs == (0.0,) * 8
    assert Distortion.create('plumb_bob', []).is_zero


@pytest.mark.parametrize('model, coeffs', [
    ('plumb_bob', [0.1, 0.2, 0.3]),
    ('plumb_bob', [0.1] * 6),
    ('rational_polynomial', [0.1] * 5),
    ('rational_polynomial', [0.1] * 4),
    ('equidistant', [0.1] * 4),
    ('fisheye', [0.1] * 5),
    ('plumb_bob', [0.1, float('nan'), 0.0, 0.0, 0.0]),
    ('plumb_bob', [0.1, float('inf'), 0.0, 0.0, 0.0]),
])
def test_distortion_create_rejects(model, coeffs):
    with pytest.raises(CalibrationError, match='expected'):
        Distortion.create(model, coeffs)


def test_paper_order_to_opencv_reorders():
    d = paper_order_to_opencv(0.0595024, -0.0776618, 6.60556e-5, -0.000618483, 0.0)
    assert d.model is DistortionModel.PLUMB_BOB
    assert d.coeffs == (0.0595024, -0.0776618, -0.000618483, 0.0, 6.60556e-5)
    assert paper_order_to_opencv(1, 2, 3, 4, 5).coeffs == (1.0, 2.0, 4.0, 5.0, 3.0)


# ---------------------------------------------------------------------- intrinsics

def test_intrinsics_from_K_round_trip():
    intr = Intrinsics(500.0, 501.0, 320.0, 240.0, 640, 480)
    assert Intrinsics.from_K(intr.K, 640, 480) == intr
    assert Intrinsics.from_K(intr.K.ravel().tolist(), 640, 480) == intr


@pytest.mark.parametrize('K', [
    [[500.0, 0.5, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]],  # skew
    [[500.0, 0.0, 320.0], [0.3, 500.0, 240.0], [0.0, 0.0, 1.0]],
    [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 2.0]],  # bad third row
    [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.1, 0.0, 1.0]],
    [[0.0] * 3] * 3,
])
def test_intrinsics_from_K_rejects(K):
    with pytest.raises(CalibrationError, match='expected K'):
        Intrinsics.from_K(np.asarray(K), 640, 480)


@pytest.mark.parametrize('kw', [
    {'fx': 0.0}, {'fy': 0.0}, {'fx': -500.0}, {'fy': -1.0}, {'fx': float('nan')},
    {'fy': float('nan')}, {'cx': float('nan')}, {'cy': float('inf')}, {'width': 0},
    {'height': 0}, {'width': -640},
])
def test_intrinsics_validate_rejects(kw):
    base = {'fx': 500.0, 'fy': 500.0, 'cx': 320.0, 'cy': 240.0, 'width': 640, 'height': 480}
    Intrinsics(**base).validate()
    base.update(kw)
    with pytest.raises(CalibrationError, match='expected'):
        Intrinsics(**base).validate()
    with pytest.raises(CalibrationError):
        CameraModel(Intrinsics(**base)).validate()


def test_camera_model_validate_rejects_bad_R_and_P():
    intr = Intrinsics(500.0, 500.0, 320.0, 240.0, 640, 480)
    CameraModel(intr).validate()
    with pytest.raises(CalibrationError):
        CameraModel(intr, rectification=(1.0, 0.0, 0.0)).validate()
    with pytest.raises(CalibrationError):
        CameraModel(intr, projection=(1.0,) * 11).validate()
    with pytest.raises(CalibrationError):
        CameraModel(intr, projection=(float('nan'),) * 12).validate()
