"""The embedded synthetic camera: depth relation, speckle warp, geometry, RGB ground truth,
materials, determinism, patterns."""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import pytest

from stereofas_ros.camera import Rig, default_rig_dir, load_rig
from stereofas_ros.errors import ConfigError
from stereofas_ros.sources import (
    Material,
    SceneKind,
    SyntheticCamera,
    SyntheticConfig,
    SyntheticFrame,
    face_texture,
)

ALL_MATERIALS = list(Material)
DISTANCES = (0.3, 0.5, 1.0)


@functools.lru_cache(maxsize=1)
def rig() -> Rig:
    return load_rig(default_rig_dir())


@functools.lru_cache(maxsize=32)
def camera(material: Material = Material.LIVE, distance_m: float = 0.5, seed: int = 0,
           motion: bool = True, scene: SceneKind = SceneKind.FACE,
           pattern: str = 'astra') -> SyntheticCamera:
    return SyntheticCamera(rig(), SyntheticConfig(material=material, distance_m=distance_m,
                                                  seed=seed, motion=motion, scene=scene,
                                                  pattern=pattern))


@functools.lru_cache(maxsize=64)
def frame(material: Material = Material.LIVE, distance_m: float = 0.5, index: int = 0,
          seed: int = 0, motion: bool = True) -> SyntheticFrame:
    return camera(material, distance_m, seed, motion).render(index)


def ncc(a: np.ndarray, b: np.ndarray) -> float:
    a = np.asarray(a, np.float64).ravel()
    b = np.asarray(b, np.float64).ravel()
    a = a - a.mean()
    b = b - b.mean()
    return float((a @ b) / math.sqrt((a @ a) * (b @ b)))


def erode(mask: np.ndarray, k: int) -> np.ndarray:
    return cv2.erode(mask.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)


def bilinear(img: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float64 bilinear samples of img at (N, 2) pixel positions (no fixed-point rounding, as
    cv2.remap would do); also the integer top-left corner of each 2x2 cell."""
    img = np.asarray(img, np.float64)
    u0 = np.floor(uv[:, 0]).astype(int)
    v0 = np.floor(uv[:, 1]).astype(int)
    fu = uv[:, 0] - u0
    fv = uv[:, 1] - v0
    top = (1 - fu) * img[v0, u0] + fu * img[v0, u0 + 1]
    bottom = (1 - fu) * img[v0 + 1, u0] + fu * img[v0 + 1, u0 + 1]
    return (1 - fv) * top + fv * bottom, u0, v0


def smooth_cells(depth: np.ndarray, mask: np.ndarray, max_second_diff_m: float = 1e-3
                 ) -> np.ndarray:
    """Pixels (top-left corners of 2x2 cells) where bilinear interpolation of ``depth`` is
    trustworthy: the 3x3-eroded mask holds and the second differences of depth along u and v
    stay below ``max_second_diff_m`` around the cell. This excludes occlusion edges and
    creases, and keeps steep but smooth slopes."""
    d = np.asarray(depth, np.float64)
    curv = np.zeros_like(d)
    curv[1:-1, :] = np.abs(d[2:] + d[:-2] - 2 * d[1:-1])
    curv[:, 1:-1] = np.maximum(curv[:, 1:-1], np.abs(d[:, 2:] + d[:, :-2] - 2 * d[:, 1:-1]))
    k = np.ones((3, 3), np.uint8)
    curv = cv2.dilate(curv.astype(np.float32), k)
    m = erode(mask, 3)
    cell = m & (curv < max_second_diff_m)
    cell[:, :-1] &= m[:, 1:]
    cell[:-1, :] &= m[1:, :]
    cell[:-1, :-1] &= m[1:, 1:]
    cell[-1, :] = False
    cell[:, -1] = False
    return cell


def pixel_grid(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float32)
    return u, v


# ---------------------------------------------------------------------- depth relation

@pytest.mark.parametrize('distance', DISTANCES)
@pytest.mark.parametrize('material', ALL_MATERIALS, ids=lambda m: m.value)
def test_disparity_is_fb_times_inverse_depth_difference(material, distance):
    cam = camera(material, distance)
    f = cam.render(5)
    r = rig()
    fb = r.ir.intrinsics.fx * r.projector.baseline_m
    assert cam.fb == pytest.approx(fb, rel=1e-12)
    z = f.depth_ir.astype(np.float64)
    assert np.all(z > 0)
    expected = fb * (1.0 / z - 1.0 / r.projector.z0_m)
    np.testing.assert_allclose(f.disparity, expected, rtol=1e-5, atol=2e-5)
    # nearer than z0 -> positive disparity, farther -> negative, as DESIGN.md states
    face = f.face_mask
    assert face.any()
    assert np.all(np.sign(f.disparity[face]) == np.sign(r.projector.z0_m - z[face]))
    # every output is finite (no NaN anywhere, for any material and distance)
    for name in ('depth_ir', 'disparity', 'depth_rgb'):
        assert np.isfinite(getattr(f, name)).all(), name


def _speckle_correlation(f: SyntheticFrame, cam: SyntheticCamera, reference: np.ndarray,
                         shift_px: float = 0.0, sign: float = 1.0) -> float:
    """NCC over the (eroded) presentation between the speckle image and the reference
    sampled at (u - d, v), times the reflectance seen in the flood IR image."""
    u, v = pixel_grid(f.depth_ir.shape)
    warped = cv2.remap(reference.astype(np.float32), u - sign * f.disparity - shift_px, v,
                       cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    reflectance = f.ir.astype(np.float32) - np.float32(cam.config.ambient_dn)
    m = erode(f.face_mask, 5)
    return ncc(f.speckle[m], (warped * reflectance)[m])


@pytest.mark.parametrize('distance', DISTANCES)
def test_warping_the_reference_by_true_disparity_reproduces_the_speckle(distance):
    cam = camera(Material.RESIN_MASK, distance)  # hard surface: sharp dots, no blur
    f = cam.render(2)
    ref = cam.reference_image()
    assert ref.dtype == np.uint16 and ref.shape == f.speckle.shape
    # enough face for the correlations: 5000 px at 1 m for f = 560 px; the area goes as fx fy
    ir = rig().ir.intrinsics
    assert erode(f.face_mask, 5).sum() > 5000 * ir.fx * ir.fy / 560.0 ** 2
    aligned = _speckle_correlation(f, cam, ref)
    # Measured: aligned 0.997; 1.5 px off 0.06-0.19; mirrored disparity 0.25-0.32.
    assert aligned > 0.95
    assert _speckle_correlation(f, cam, ref, shift_px=1.5) < 0.35
    assert _speckle_correlation(f, cam, ref, shift_px=-1.5) < 0.35
    assert _speckle_correlation(f, cam, ref, sign=-1.0) < 0.45
    # The face's disparity varies (it is not a plane): warping by its mean value is worse.
    flat = f.disparity.copy()
    flat[:] = float(np.mean(f.disparity[f.face_mask]))
    flat_frame = SyntheticFrame(**{**f.__dict__, 'disparity': flat})
    assert _speckle_correlation(flat_frame, cam, ref) < aligned - 0.05


def test_skin_blurs_the_dots_but_the_relation_holds():
    live = camera(Material.LIVE, 0.5)
    resin = camera(Material.RESIN_MASK, 0.5)
    f_live = live.render(2)
    sharp_ref = live.reference_image()
    # Against the blurred pattern (what skin shows) the warp relation is exact...
    assert _speckle_correlation(f_live, live, live.projector.material_pattern) > 0.95
    # ...and against the sharp reference it is visibly lower than for the hard resin mask.
    live_sharp = _speckle_correlation(f_live, live, sharp_ref)
    resin_sharp = _speckle_correlation(resin.render(2), resin, resin.reference_image())
    assert live_sharp < resin_sharp - 0.1


def test_reference_image_is_the_pattern_at_z0():
    cam = camera(Material.LIVE, 0.5)
    ref = cam.reference_image()
    assert ncc(ref, cam.projector.pattern) > 0.999
    assert int(ref.max()) > 20000  # uses the 16-bit range
    # A wall at z0 has zero disparity; its speckle image is the reference pattern, whatever
    # presentation material is configured (a wall does not scatter light like skin).
    for material in (Material.RESIN_MASK, Material.LIVE, Material.SILICONE_MASK):
        wall = camera(material, rig().projector.z0_m, scene=SceneKind.PLANE)
        f = wall.render(0)
        np.testing.assert_allclose(f.disparity, 0.0, atol=1e-4)
        assert ncc(f.speckle, wall.reference_image()) > 0.97, material
    # and the background wall behind a live face shows sharp dots too
    cam = camera(Material.LIVE, 0.5)
    f = cam.render(0)
    u, v = pixel_grid(f.depth_ir.shape)
    ref = cv2.remap(cam.reference_image().astype(np.float32), u - f.disparity, v,
                    cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    wall_px = ~cv2.dilate(f.face_mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert ncc(f.speckle[wall_px], ref[wall_px]) > 0.97


# ------------------------------------------------------------------------ determinism

def _arrays(f: SyntheticFrame) -> dict[str, np.ndarray]:
    return {k: v for k, v in f.__dict__.items() if isinstance(v, np.ndarray)}


def test_same_seed_and_index_give_identical_frames():
    a = camera(Material.LIVE, 0.5, seed=3).render(11)
    # a separately constructed camera with the same config, rendering in another order
    other = SyntheticCamera(rig(), SyntheticConfig(material=Material.LIVE, distance_m=0.5,
                                                   seed=3))
    other.render(4)
    b = other.render(11)
    assert a.index == b.index == 11 and a.time_s == b.time_s
    arrays_a, arrays_b = _arrays(a), _arrays(b)
    assert set(arrays_a) >= {'rgb', 'ir', 'speckle', 'depth_ir', 'disparity', 'depth_rgb',
                             'face_mask'}
    for k in arrays_a:
        np.testing.assert_array_equal(arrays_a[k], arrays_b[k], err_msg=k)


def test_different_index_moves_the_head():
    cam = camera(Material.LIVE, 0.5, seed=3)
    a, b = cam.render(0), cam.render(15)
    assert b.time_s == pytest.approx(15 / cam.config.fps)
    assert not np.array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.ir, b.ir)
    # not just noise: the geometry moved by more than a millimetre somewhere on the face
    both = a.face_mask & b.face_mask
    assert float(np.max(np.abs(a.depth_ir[both] - b.depth_ir[both]))) > 1e-3
    assert not np.array_equal(a.face_mask, b.face_mask)


def test_time_offset_moves_the_motion_clock():
    """Frame i is at time_offset_s + i / fps: an offset of 10 frame periods shows, at frame
    5, the pose of frame 15 without an offset (what the driver uses across an fps change)."""
    plain = camera(Material.LIVE, 0.5, seed=3)
    shifted = SyntheticCamera(rig(), SyntheticConfig(material=Material.LIVE, distance_m=0.5,
                                                     seed=3, time_offset_s=10 / 30.0))
    assert shifted.config.time_s(5) == pytest.approx(plain.config.time_s(15))
    a, b = shifted.render(5), plain.render(15)
    assert a.time_s == pytest.approx(b.time_s)
    p, q = shifted.pose(5), plain.pose(15)
    for k in ('a0', 'b0', 'zc', 'roll', 'yaw'):
        assert getattr(p, k) == pytest.approx(getattr(q, k), abs=1e-12), k
    np.testing.assert_allclose(a.depth_ir, b.depth_ir, atol=1e-6)


def test_different_seed_changes_only_the_noise():
    a = camera(Material.LIVE, 0.5, seed=1).render(6)
    b = camera(Material.LIVE, 0.5, seed=2).render(6)
    np.testing.assert_array_equal(a.depth_ir, b.depth_ir)
    np.testing.assert_array_equal(a.depth_rgb, b.depth_rgb)
    for name in ('ir', 'speckle', 'rgb'):
        x, y = getattr(a, name), getattr(b, name)
        assert not np.array_equal(x, y), name
        diff = x.astype(np.float64) - y.astype(np.float64)
        # two independent noise draws (noise_dn = 1, RGB 1.5) differ by ~1.4-2 DN rms
        assert 0.5 < float(diff.std()) < 4.0, name
        assert abs(float(diff.mean())) < 0.2, name


# ----------------------------------------------------------------------- face geometry

LANDMARKS = {  # face-local metres, x to the subject's image right, y down; rough anatomy
    'nose_tip': (0.0, 0.018),
    'cheek_l': (-0.05, 0.03), 'cheek_r': (0.05, 0.03),
    'eye_socket_l': (-0.032, -0.03), 'eye_socket_r': (0.032, -0.03),
    'cheekbone_l': (-0.045, 0.01), 'cheekbone_r': (0.045, 0.01),
}


def _landmark_depths(cam: SyntheticCamera) -> dict[str, float]:
    pose = cam.pose(0)
    assert (pose.a0, pose.b0, pose.roll, pose.yaw) == (0.0, 0.0, 0.0, 0.0)
    out = {}
    for name, (x, y) in LANDMARKS.items():
        a = np.array([[x / pose.zc]], np.float32)
        b = np.array([[y / pose.zc]], np.float32)
        z, mask, _ = cam.surface(a, b, pose, np.full((1, 1), 10.0, np.float32))
        assert bool(mask[0, 0]), name
        out[name] = float(z[0, 0])
    return out


def test_face_is_face_shaped_not_a_sphere():
    cam = camera(Material.LIVE, 0.5, motion=False)
    z = _landmark_depths(cam)
    # the nose sticks out far beyond a head ellipsoid's curvature
    for side in ('l', 'r'):
        assert z['nose_tip'] < z[f'cheek_{side}'] - 0.02
        # On a sphere / ellipsoid the eye sockets (nearer the centre) would be nearer than the
        # cheekbones; on a face they are recessed behind them.
        assert z[f'eye_socket_{side}'] > z[f'cheekbone_{side}'] + 0.005
    assert z['eye_socket_l'] == pytest.approx(z['eye_socket_r'], abs=1e-4)  # symmetric
    # the same relations in the face texture's relief (toward the camera)
    tex = face_texture()
    half_h, half_w = (np.array(tex.shape[:2]) - 1) / 2

    def h(x: float, y: float) -> float:
        res = 0.0005
        return float(tex[int(round(half_h + y / res)), int(round(half_w + x / res)), 0])

    assert h(*LANDMARKS['nose_tip']) > h(*LANDMARKS['cheek_l']) + 0.02
    assert h(*LANDMARKS['eye_socket_r']) < h(*LANDMARKS['cheekbone_r']) - 0.005


@pytest.mark.parametrize('smooth', [False, True], ids=['skin', 'cast_mask'])
def test_face_relief_has_no_cliffs(smooth):
    """A face is a smooth surface away from its outline: between neighbouring 0.5 mm texels
    inside 80 % of the head ellipse the relief changes by at most ~1 mm (measured 1.05 mm on
    the nose's flanks). A step of several mm would be a fake depth edge for every depth and
    D2C check to trip on."""
    from stereofas_ros.sources import FACE_HALF_H, FACE_HALF_W, TEX_RES

    tex = face_texture(smooth)
    h = tex[..., 0].astype(np.float64)
    ny, nx = h.shape
    x = (np.arange(nx) - (nx - 1) / 2)[None, :] * TEX_RES
    y = (np.arange(ny) - (ny - 1) / 2)[:, None] * TEX_RES
    inner = ((x / FACE_HALF_W) ** 2 + (y / FACE_HALF_H) ** 2 < 0.8 ** 2)[:-1, :-1]
    step = np.maximum(np.abs(np.diff(h, axis=0))[:, :-1], np.abs(np.diff(h, axis=1))[:-1, :])
    worst = np.unravel_index(np.argmax(np.where(inner, step, 0.0)), step.shape)
    assert float(step[inner].max()) < 0.002, (
        f'{step[worst] * 1000:.1f} mm step in the face relief at face-local'
        f' x = {x[0, worst[1]]:.4f} m, y = {y[worst[0], 0]:.4f} m'
    )


def test_rendered_depth_matches_the_surface_and_the_nose_is_nearest():
    cam = camera(Material.LIVE, 0.5, motion=False)
    f = cam.render(0)
    ir = rig().ir
    pose = cam.pose(0)
    for name, zl in _landmark_depths(cam).items():
        x, y = LANDMARKS[name]
        px = ir.project(np.array([x / pose.zc * zl, y / pose.zc * zl, zl]))
        sampled, _, _ = bilinear(f.depth_ir, px[None, :])
        assert sampled[0] == pytest.approx(zl, abs=1e-3), name
        assert f.face_mask[int(round(px[1])), int(round(px[0]))], name
    nose = ir.project(np.array([0.0, LANDMARKS['nose_tip'][1] / pose.zc * 0.47, 0.47]))
    depth = np.where(f.face_mask, f.depth_ir, np.inf)
    v, u = np.unravel_index(np.argmin(depth), depth.shape)
    assert abs(u - nose[0]) < 8 and abs(v - nose[1]) < 8
    # the face spans several centimetres of depth (a sheet would not)
    span = float(np.ptp(f.depth_ir[f.face_mask]))
    assert span > 0.03


def test_face_mask_is_in_the_middle_at_half_a_metre():
    f = frame(Material.LIVE, 0.5, 0)
    ir = rig().ir
    m = f.face_mask
    v, u = np.nonzero(m)
    assert m.sum() > 0
    assert abs(u.mean() - ir.intrinsics.cx) < 0.1 * ir.width
    assert abs(v.mean() - ir.intrinsics.cy) < 0.1 * ir.height
    assert not m[0].any() and not m[-1].any() and not m[:, 0].any() and not m[:, -1].any()
    # a ~15 cm wide face at 0.5 m is ~0.15 fx / 0.5 px wide (~136 px at the paper's fx 452.9)
    width_px = u.max() - u.min() + 1
    fx = ir.intrinsics.fx
    assert 0.15 * fx / 0.5 * 0.7 < width_px < 0.15 * fx / 0.5 * 1.3
    assert f.face_mask_rgb.shape == f.depth_rgb.shape and f.face_mask_rgb.any()


# -------------------------------------------------------------------- RGB ground truth

@pytest.mark.parametrize('index', [0, 17])
@pytest.mark.parametrize('material', [Material.LIVE, Material.PRINT], ids=lambda m: m.value)
def test_depth_rgb_agrees_with_ir_points_seen_from_the_rgb_camera(material, index):
    """IR presentation pixels, back-projected with depth_ir (IR model, distortion included),
    moved by T_rgb_from_ir and projected with the RGB model, land on RGB pixels whose
    depth_rgb is their RGB-frame Z (bilinear sample; occlusion edges and creases skipped)."""
    r = rig()
    f = frame(material, 0.5, index)
    v, u = np.nonzero(f.face_mask)
    pts_ir = r.ir.unproject(np.stack([u, v], axis=-1).astype(np.float64),
                            f.depth_ir[v, u].astype(np.float64))
    pts_rgb = r.T_rgb_from_ir.apply(pts_ir)
    uv = r.rgb.project(pts_rgb)
    inside = ((uv[:, 0] >= 0) & (uv[:, 0] < r.rgb.width - 1)
              & (uv[:, 1] >= 0) & (uv[:, 1] < r.rgb.height - 1))
    uv, z = uv[inside], pts_rgb[inside, 2]
    sampled, u0, v0 = bilinear(f.depth_rgb, uv)
    ok = smooth_cells(f.depth_rgb, f.face_mask_rgb)[v0, u0]
    assert ok.sum() > 0.8 * len(z)
    err_mm = np.abs(sampled[ok] - z[ok]) * 1000.0
    assert float(err_mm.max()) < 0.5, f'{(err_mm > 0.5).sum()} of {ok.sum()} pixels off'
    # the distortion and the extrinsics matter at this tolerance (not a vacuous check)
    naive = np.stack([u, v], axis=-1)[inside]
    assert float(np.abs(naive - uv).max()) > 3.0


@pytest.mark.parametrize('material', [Material.LIVE, Material.PRINT], ids=lambda m: m.value)
def test_rgb_presentation_pixels_lie_on_the_presentation(material):
    """The other direction: every RGB pixel that depth_rgb / face_mask_rgb put on the
    presentation, back-projected with the RGB model and moved into the IR frame, lands on (or
    within 2 px of) the IR image's presentation, at the depth depth_ir shows there."""
    r = rig()
    f = frame(material, 0.3, 17)
    v, u = np.nonzero(f.face_mask_rgb)
    pts_rgb = r.rgb.unproject(np.stack([u, v], axis=-1).astype(np.float64),
                              f.depth_rgb[v, u].astype(np.float64))
    pts_ir = r.T_rgb_from_ir.inverse().apply(pts_rgb)
    uv = r.ir.project(pts_ir)
    inside = ((uv[:, 0] >= 0) & (uv[:, 0] < r.ir.width - 1)
              & (uv[:, 1] >= 0) & (uv[:, 1] < r.ir.height - 1))
    assert inside.sum() > 10000  # the RGB view is wider: some of it is outside the IR image
    uv, z = uv[inside], pts_ir[inside, 2]
    sampled, u0, v0 = bilinear(f.depth_ir, uv)
    near_face = cv2.dilate(f.face_mask.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    off = ~near_face[v0, u0]
    assert off.sum() == 0, (
        f'{off.sum()} RGB pixels marked as presentation have their ground-truth point more '
        'than 2 px outside the IR presentation'
    )
    ok = smooth_cells(f.depth_ir, f.face_mask)[v0, u0]
    err_mm = np.abs(sampled[ok] - z[ok]) * 1000.0
    assert float(err_mm.max()) < 0.5


# -------------------------------------------------------------------------- materials

def _means(material: Material) -> tuple[float, float]:
    f = frame(material, 0.5, 0)
    return float(f.rgb[f.face_mask_rgb].mean()), float(f.ir[f.face_mask].mean())


def test_replay_is_bright_in_rgb_and_dark_at_960nm():
    rgb_live, ir_live = _means(Material.LIVE)
    rgb_replay, ir_replay = _means(Material.REPLAY)
    assert rgb_replay > rgb_live + 20  # measured 197 vs 130
    assert ir_replay < 0.6 * ir_live  # measured 30 vs 71
    # print paper is bright at 960 nm, unlike a screen
    _, ir_print = _means(Material.PRINT)
    assert ir_print > 2 * ir_replay


def test_print_is_flat_and_the_live_face_has_relief():
    pr = frame(Material.PRINT, 0.5, 0)
    live = frame(Material.LIVE, 0.5, 0)
    assert pr.face_mask.sum() > 10000
    assert float(np.std(pr.depth_ir[pr.face_mask])) < 0.005
    assert float(np.ptp(live.depth_ir[live.face_mask])) > 0.03
    assert float(np.std(live.depth_ir[live.face_mask])) > 0.01


@pytest.mark.parametrize('material', ALL_MATERIALS, ids=lambda m: m.value)
def test_every_material_renders_finite_images(material):
    f = frame(material, 0.5, 3)
    h, w = rig().ir.height, rig().ir.width
    hc, wc = rig().rgb.height, rig().rgb.width
    assert f.rgb.shape == (hc, wc, 3) and f.rgb.dtype == np.uint8
    for name in ('ir', 'speckle'):
        img = getattr(f, name)
        assert img.shape == (h, w) and img.dtype == np.uint8
        assert img[f.face_mask].std() > 1.0  # not blank
    assert f.ir_in_rgb.shape == (hc, wc)
    for name in ('depth_ir', 'disparity'):
        arr = getattr(f, name)
        assert arr.shape == (h, w) and arr.dtype == np.float32
        assert np.isfinite(arr).all(), name
    assert f.depth_rgb.shape == (hc, wc) and np.isfinite(f.depth_rgb).all()
    assert f.face_mask.dtype == bool and f.face_mask.any()
    assert np.all(f.depth_ir > 0)
    mm = f.depth_ir_mm
    assert mm.dtype == np.uint16
    np.testing.assert_array_equal(mm, np.rint(f.depth_ir * 1000).astype(np.uint16))


@pytest.mark.parametrize('kw', [
    {'distance_m': 0.1}, {'distance_m': 6.0}, {'distance_m': float('nan')},
    {'distance_m': -0.5}, {'fps': 0.0}, {'fps': -30.0}, {'fps': 5000.0},
    {'fps': float('nan')}, {'background_m': 0.55}, {'noise_dn': -1.0},
    {'time_offset_s': float('nan')}, {'time_offset_s': float('inf')},
])
def test_config_validate_rejects(kw):
    SyntheticConfig().validate()
    with pytest.raises(ConfigError, match='expected'):
        SyntheticConfig(**kw).validate()
    with pytest.raises(ConfigError):
        SyntheticCamera(rig(), SyntheticConfig(**kw))


# ------------------------------------------------------------------------ plane scene

@pytest.mark.parametrize('distance', [0.4, 0.6, 1.2])
def test_plane_scene_is_a_flat_wall_at_the_distance(distance):
    cam = camera(Material.LIVE, distance, scene=SceneKind.PLANE)
    f = cam.render(9)
    np.testing.assert_allclose(f.depth_ir, distance, rtol=1e-6)
    assert not f.face_mask.any()
    fb = cam.fb
    np.testing.assert_allclose(f.disparity, fb * (1 / distance - 1 / 0.6), atol=1e-4)
    # The RGB camera sees the wall Z_ir = distance along its pixel rays r (z = 1): the point
    # s r (RGB frame) is R^T (s r - t) in the IR frame, so s = (distance + (R^T t)_z) / (R^T r)_z.
    ext = rig().T_rgb_from_ir
    rays = rig().rgb.pixel_rays()
    rays_ir_z = rays[..., 0] * ext.R[0, 2] + rays[..., 1] * ext.R[1, 2] + ext.R[2, 2]
    s = (distance + (ext.R.T @ ext.t)[2]) / rays_ir_z
    np.testing.assert_allclose(f.depth_rgb, s, rtol=1e-6)
    assert np.ptp(s) > 1e-3 * distance  # the rig's rotation tilts the wall in the RGB frame
    # no head motion on a wall
    np.testing.assert_array_equal(f.depth_ir, cam.render(40).depth_ir)


# --------------------------------------------------------------------------- patterns

# The pattern tests use a material without sub-surface blur so that they check the pattern
# alone (test_reference_image_is_the_pattern_at_z0 covers the wall's sharpness).
HARD = Material.RESIN_MASK


def test_random_pattern_is_used_and_seeded():
    a = camera(HARD, 0.6, seed=1, scene=SceneKind.PLANE, pattern='random')
    b = camera(HARD, 0.6, seed=2, scene=SceneKind.PLANE, pattern='random')
    fa = a.render(0)
    assert np.isfinite(a.projector.pattern).all() and a.projector.pattern.max() > 0.5
    assert ncc(fa.speckle, a.reference_image()) > 0.95
    assert ncc(a.reference_image(), b.reference_image()) < 0.3
    astra = camera(HARD, 0.6, seed=1, scene=SceneKind.PLANE)
    assert ncc(astra.reference_image(), a.reference_image()) < 0.3


@pytest.mark.parametrize('size', [(640, 400), (1280, 800)])
def test_pattern_from_a_png_path(tmp_path, size):
    w, h = size
    rng = np.random.default_rng(5)
    dots = np.zeros((h, w), np.float32)
    dots[rng.integers(0, h, w * h // 12), rng.integers(0, w, w * h // 12)] = 1.0
    dots = cv2.GaussianBlur(dots, (0, 0), 0.8 * w / 640)
    png = (np.clip(dots / dots.max() * 1.5, 0, 1) * 65535).astype(np.uint16)
    path = tmp_path / 'pattern.png'
    assert cv2.imwrite(str(path), png)
    cam = SyntheticCamera(rig(), SyntheticConfig(material=HARD, scene=SceneKind.PLANE,
                                                 distance_m=0.6, pattern=str(path)))
    f = cam.render(0)
    expected = cv2.resize(png.astype(np.float32), (640, 400), interpolation=cv2.INTER_AREA)
    assert ncc(f.speckle, expected) > 0.95
    assert ncc(cam.reference_image(), expected) > 0.98
    with pytest.raises(ConfigError):
        SyntheticCamera(rig(), SyntheticConfig(pattern=str(tmp_path / 'missing.png')))


def test_shipped_reference_is_the_synthetic_cameras():
    """config/rig/reference.png is what the default synthetic camera sees at z0 (no drift)."""
    import cv2

    from stereofas_ros.camera import default_rig_dir, load_rig
    from stereofas_ros.sources import SyntheticCamera

    rig = load_rig(default_rig_dir())
    shipped = cv2.imread(rig.projector.reference, cv2.IMREAD_UNCHANGED)
    assert shipped is not None and shipped.dtype == np.uint16
    np.testing.assert_array_equal(shipped, SyntheticCamera(rig).reference_image())


def test_board_scene_through_both_cameras():
    """scene='board': the ring board, a new pose each frame, found in IR and RGB at the
    projections of its true pose through each camera (distortion included)."""
    from stereofas_ros.calibration import project_board
    from stereofas_ros.camera import default_rig_dir, load_rig
    from stereofas_ros.sources import SceneKind, SyntheticCamera, SyntheticConfig

    rig = load_rig(default_rig_dir())
    cam = SyntheticCamera(rig, SyntheticConfig(scene=SceneKind.BOARD, board_poses=5))
    scene = cam.board_scene
    seen = []
    for i in range(3):
        f = cam.render(i)
        T = scene.pose(i)
        for img, model, pose in ((f.ir, rig.ir, T), (f.rgb, rig.rgb, scene.pose_rgb(T))):
            det = scene.board.detect(img)
            assert det.ok, det.reason
            err = np.linalg.norm(det.points - project_board(scene.board, model, pose), axis=1)
            assert np.median(err) < 0.2 and err.max() < 0.6
        seen.append(f.ir)
        # Board depth is the plane's: the speckle relation holds there as well.
        np.testing.assert_allclose(f.disparity, cam.fb * (1 / f.depth_ir - 1 / 0.6), rtol=1e-5,
                                   atol=1e-4)
    assert not np.array_equal(seen[0], seen[1])  # the pose changes from frame to frame
    np.testing.assert_array_equal(cam.render(5).ir, cam.render(5).ir)
