"""D2C: depth and IR registered to the RGB camera (paper eq. (11)).

Checked against the synthetic camera's ground truth (depth and IR rendered directly in the RGB
frame), against cv2.registerDepth, against the camera module's own project / unproject, and on
a D435-like rig whose colour camera samples 1.57x more finely than its depth camera.
"""

from __future__ import annotations

import functools
import subprocess
import sys
from dataclasses import replace

import cv2
import numpy as np
import pytest

from stereofas_ros.align import (
    CLOUD_DTYPE,
    POINT_FIELDS,
    POINT_STEP,
    D2COptions,
    DepthToColor,
    make_rgbi,
    pack_point_cloud,
    pack_rgb,
    point_cloud,
    register_image,
)
from stereofas_ros.camera import (
    CameraModel,
    Distortion,
    Extrinsics,
    Intrinsics,
    Rig,
    default_rig_dir,
    load_rig,
)
from stereofas_ros.errors import CalibrationError, ConfigError, ImageFormatError
from stereofas_ros.sources import Material, SyntheticCamera, SyntheticConfig

NO_FILL = D2COptions(fill_upsampling_holes=False)
SCENES = {
    'live_0.5m': SyntheticConfig(material=Material.LIVE, distance_m=0.5),
    'live_0.3m': SyntheticConfig(material=Material.LIVE, distance_m=0.3),
    'print_0.5m': SyntheticConfig(material=Material.PRINT, distance_m=0.5),
}


@functools.lru_cache(maxsize=1)
def default_rig() -> Rig:
    return load_rig(default_rig_dir())


@functools.lru_cache(maxsize=1)
def pinhole_rig() -> Rig:
    """The default rig with a distortion-free IR camera (what cv2.registerDepth assumes)."""
    r = default_rig()
    return Rig(replace(r.ir, distortion=Distortion()), r.rgb, r.T_rgb_from_ir, r.projector)


@functools.lru_cache(maxsize=8)
def frame(scene: str, pinhole: bool = False, index: int = 5):
    rig = pinhole_rig() if pinhole else default_rig()
    return SyntheticCamera(rig, SCENES[scene]).render(index)


@functools.lru_cache(maxsize=4)
def aligner(pinhole: bool = False, fill: bool = True) -> DepthToColor:
    rig = pinhole_rig() if pinhole else default_rig()
    return DepthToColor(rig.ir, rig.rgb, rig.T_rgb_from_ir, None if fill else NO_FILL)


def near_discontinuity(depth_m: np.ndarray, px: int = 3, rel: float = 0.03) -> np.ndarray:
    """Pixels within ``px`` of a jump of more than ``rel`` (relative) between neighbours."""
    z = depth_m.astype(np.float64)
    jump = np.zeros(z.shape, bool)
    dx = np.abs(np.diff(z, axis=1)) > rel * np.minimum(z[:, 1:], z[:, :-1])
    dy = np.abs(np.diff(z, axis=0)) > rel * np.minimum(z[1:], z[:-1])
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:] |= dy
    jump[:-1] |= dy
    k = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return cv2.dilate(jump.astype(np.uint8), k).astype(bool)


def agree_mm(a: np.ndarray, b: np.ndarray) -> tuple[int, float]:
    """(pixels valid in both, fraction of them within 1 mm)."""
    both = (a > 0) & (b > 0)
    diff = np.abs(a.astype(np.int64) - b.astype(np.int64))[both]
    return int(both.sum()), float(np.mean(diff <= 1))


def cv2_register(rig: Rig, depth: np.ndarray, dilation: bool) -> np.ndarray:
    return cv2.registerDepth(rig.ir.K, rig.rgb.K, rig.rgb.distortion.array,
                             rig.T_rgb_from_ir.matrix, depth, (rig.rgb.width, rig.rgb.height),
                             depthDilation=dilation)


# --------------------------------------------------------------------------- ground truth

@pytest.mark.parametrize('scene', list(SCENES))
def test_aligned_depth_matches_ground_truth(scene):
    f = frame(scene)
    a = aligner().align(f.depth_ir_mm)
    assert a.depth_mm.dtype == np.uint16 and a.depth_mm.shape == (480, 640)
    gt_mm = f.depth_rgb.astype(np.float64) * 1000.0
    both = (a.depth_mm > 0) & (gt_mm > 0)
    # the RGB camera sees more than the depth camera vertically: ~75 % of it has depth
    assert both.mean() > 0.7
    mask = both & ~near_discontinuity(f.depth_rgb)
    assert mask.sum() > 0.95 * both.sum()
    rel = np.abs(a.depth_mm[mask] - gt_mm[mask]) / gt_mm[mask]
    assert np.mean(rel <= 0.01) >= 0.99, np.mean(rel <= 0.01)
    # the face itself (not just the wall) is aligned
    face = f.face_mask_rgb & mask
    assert face.sum() > 10000
    rel_face = np.abs(a.depth_mm[face] - gt_mm[face]) / gt_mm[face]
    assert np.mean(rel_face <= 0.01) >= 0.99
    # on the wall: input and output rounding (0.5 + 0.5 mm) plus half a pixel of its slope
    # (~0.15 mm); placing points without the RGB distortion would reach ~1.9 mm
    wall = mask & ~f.face_mask_rgb
    assert np.max(np.abs(a.depth_mm[wall] - gt_mm[wall])) <= 1.5


@pytest.mark.parametrize('scene', list(SCENES))
def test_registered_ir_matches_ir_rendered_in_rgb(scene):
    f = frame(scene)
    al = aligner()
    a = al.align(f.depth_ir_mm)
    ir = al.align_image(f.ir)
    assert ir.dtype == np.uint8 and ir.shape == (480, 640)
    assert np.all(ir[a.depth_mm == 0] == 0)
    face = f.face_mask_rgb & (a.depth_mm > 0) & ~near_discontinuity(f.depth_rgb)
    got = ir[face].astype(np.float64)
    want = f.ir_in_rgb[face].astype(np.float64)
    assert np.corrcoef(got, want)[0, 1] > 0.95
    assert np.median(np.abs(got - want)) <= 2.0  # frame.ir has ~1 DN noise, ir_in_rgb none


def reference_alignment(ir, rgb, ext, us, vs, z_mm):
    """A float64 reference of eq. (11) with the camera module's project / unproject and a
    z-buffer in Python: {(row, col): (z_mm, source)} and the set of pixels to ignore (a point
    within 1e-3 px of a rounding tie could land on either side, and one whose depth is within
    1e-3 mm of a rounding tie could round either way in float32: with a rotation, depths have
    every fractional part)."""
    pts = ext.apply(ir.unproject(np.stack([us, vs], -1).astype(np.float64), z_mm / 1000.0))
    uv = rgb.project(pts)
    z_exact = pts[:, 2] * 1000.0
    z = np.floor(z_exact + 0.5).astype(np.int64)
    depth_tie = np.abs(z_exact - np.floor(z_exact) - 0.5) < 1e-3
    src = vs * ir.width + us
    best: dict[tuple[int, int], tuple[int, int]] = {}
    ignore = set()
    for (u, v), zz, s, tie in zip(uv, z, src, depth_tie, strict=True):
        cells = {(int(np.floor(v + dv + 0.5)), int(np.floor(u + du + 0.5)))
                 for du in (-1e-3, 1e-3) for dv in (-1e-3, 1e-3)}
        if len(cells) > 1 or tie:
            ignore |= cells
        r, c = int(np.floor(v + 0.5)), int(np.floor(u + 0.5))
        if 0 <= r < rgb.height and 0 <= c < rgb.width:
            best[(r, c)] = min(best.get((r, c), (zz, s)), (zz, s))
    return best, ignore


@pytest.mark.parametrize('distortion', [
    None, ('rational_polynomial', [0.2, -0.1, 0.001, -0.0005, 0.01, 0.15, -0.05, 0.005])])
def test_register_is_eq11_pixel_by_pixel(distortion):
    """Sparse depth: every RGB pixel holds what a float64 reference of eq. (11) gives (IR
    unproject with undistortion -> T_rgb_from_ir -> RGB project with distortion, nearest
    wins), and nothing else is written. Also with the 8-coefficient rational model."""
    rig = default_rig()
    rgb = rig.rgb if distortion is None else replace(
        rig.rgb, distortion=Distortion.create(*distortion))
    al = DepthToColor(rig.ir, rgb, rig.T_rgb_from_ir, NO_FILL)
    rng = np.random.default_rng(3)
    vs, us = np.mgrid[2:400:9, 3:640:11]
    us, vs = us.ravel(), vs.ravel()
    z_mm = rng.integers(250, 4000, us.size).astype(np.uint16)
    depth = np.zeros((400, 640), np.uint16)
    depth[vs, us] = z_mm
    a = al.align(depth)
    best, ignore = reference_alignment(rig.ir, rgb, rig.T_rgb_from_ir, us, vs, z_mm)
    assert len(best) > 2000
    checked = 0
    for (r, c), (zz, s) in best.items():
        if (r, c) in ignore:
            continue
        assert (a.depth_mm[r, c], a.source_index[r, c]) == (zz, s), (r, c)
        checked += 1
    assert checked > 0.99 * len(best)
    written = {(int(r), int(c)) for r, c in zip(*np.nonzero(a.depth_mm), strict=True)}
    assert not (written - set(best) - ignore)  # nothing else is written


def test_nearest_wins_where_two_depth_pixels_land_on_one_rgb_pixel():
    ir = CameraModel(Intrinsics(100.0, 100.0, 1.5, 1.5, 4, 4))
    rgb = CameraModel(Intrinsics(25.0, 25.0, 0.5, 0.5, 2, 2))  # 4x coarser: 2x2 -> 1 pixel
    al = DepthToColor(ir, rgb, Extrinsics(), NO_FILL)
    depth = np.full((4, 4), 1000, np.uint16)
    depth[0, 0] = 700
    depth[0, 1] = 800
    a = al.align(depth)
    assert a.depth_mm[0, 0] == 700
    assert a.source_index[0, 0] == 0
    assert a.depth_mm[1, 1] == 1000


# ------------------------------------------------------------------------------- OpenCV

@pytest.mark.parametrize('fill', [False, True], ids=['direct-hits', 'footprint-fill'])
@pytest.mark.parametrize('scene', list(SCENES))
def test_agrees_with_cv2_register_depth(scene, fill):
    """cv2.registerDepth assumes an undistorted depth image, so the IR model here has no
    distortion (the RGB one has the paper's). With depthDilation=False cv2 keeps direct hits
    only; ours with or without the footprint fill has the same direct hits. (On the paper's
    rig the RGB camera is not coarser than the IR one everywhere — equal fx — so the fill
    also covers ~1 % of the image that no depth pixel hits directly: cv2 leaves those empty.)"""
    rig = pinhole_rig()
    d = frame(scene, pinhole=True).depth_ir_mm
    direct = aligner(pinhole=True, fill=False).align_depth(d)
    ours = aligner(pinhole=True, fill=fill).align_depth(d)
    ref = cv2_register(rig, d, dilation=False)
    np.testing.assert_array_equal(ours[direct > 0], direct[direct > 0])
    n, within = agree_mm(direct, ref)
    assert n > 0.7 * ours.size
    assert within >= 0.999, within
    assert np.mean((direct > 0) == (ref > 0)) >= 0.999
    if not fill:
        assert np.array_equal(ours, direct)


def test_agrees_with_cv2_on_undistorted_depth():
    """The default rig (distorted IR): undistort the depth first (nearest-neighbour remap) and
    feed the undistorted image to both."""
    rig = default_rig()
    d = frame('live_0.5m').depth_ir_mm
    mx, my = cv2.initUndistortRectifyMap(rig.ir.K, rig.ir.distortion.array, None, rig.ir.K,
                                         (640, 400), cv2.CV_32FC1)
    du = cv2.remap(d, mx, my, cv2.INTER_NEAREST)
    ours = aligner(pinhole=True, fill=False).align_depth(du)
    n, within = agree_mm(ours, cv2_register(pinhole_rig(), du, dilation=False))
    assert n > 0.7 * ours.size and within >= 0.999


def test_cv2_is_in_the_main_module():
    assert hasattr(cv2, 'registerDepth')


# ------------------------------------------------------------------- upsampling holes

def d435_like() -> tuple[CameraModel, CameraModel, Extrinsics]:
    depth = CameraModel(Intrinsics(390.0, 390.0, 319.5, 239.5, 640, 480), name='depth')
    color = CameraModel(Intrinsics(613.0, 613.0, 639.5, 359.5, 1280, 720), name='color')
    return depth, color, Extrinsics.create(np.eye(3), [0.015, 0.0, 0.0])


def wall_depth(ir: CameraModel, tilt_deg: float, dist_mm: float) -> np.ndarray:
    """Depth (float mm, IR frame) of the plane n . X = dist, n = (sin tilt, 0, cos tilt)."""
    rays = ir.pixel_rays()
    th = np.radians(tilt_deg)
    return dist_mm / (np.sin(th) * rays[..., 0] + np.cos(th))


def covered_by_depth(ir, rgb, ext, tilt_deg, dist_mm, margin_px=1.0) -> np.ndarray:
    """RGB pixels whose view of the wall the depth camera also sees (inside its image by
    ``margin_px``): the region where the aligned depth should be dense."""
    inv = ext.inverse()  # RGB -> IR
    rays = rgb.pixel_rays()
    dirs = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], -1) @ inv.R.T
    o = inv.t * 1000.0
    th = np.radians(tilt_deg)
    n = np.array([np.sin(th), 0.0, np.cos(th)])
    s = (dist_mm - n @ o) / (dirs @ n)
    uv = ir.project(o + s[..., None] * dirs)
    lo, hi_u, hi_v = margin_px - 0.5, ir.width - 0.5 - margin_px, ir.height - 0.5 - margin_px
    return (uv[..., 0] > lo) & (uv[..., 0] < hi_u) & (uv[..., 1] > lo) & (uv[..., 1] < hi_v)


@pytest.mark.parametrize('tilt_deg,dist_mm', [(0.0, 800.0), (20.0, 1000.0), (-35.0, 600.0),
                                              (35.0, 600.0)])
def test_d435_like_upsampling_has_no_lattice_of_holes(tilt_deg, dist_mm):
    """Colour f = 613 px over depth f = 390 px. (35 deg, 0.6 m): footprints at their own
    pixel's depth leave parallax gaps without the 0.1 px margin (98.5 % coverage)."""
    ir, rgb, ext = d435_like()
    depth = np.rint(wall_depth(ir, tilt_deg, dist_mm)).astype(np.uint16)
    full = DepthToColor(ir, rgb, ext)
    direct = DepthToColor(ir, rgb, ext, NO_FILL)
    assert full.footprint_fraction == 1.0
    a = full.align(depth)
    b = direct.align(depth)
    region = covered_by_depth(ir, rgb, ext, tilt_deg, dist_mm)
    assert region.mean() > 0.5
    cov_direct = float(np.mean(b.depth_mm[region] > 0))
    cov_full = float(np.mean(a.depth_mm[region] > 0))
    assert cov_direct < 0.6, cov_direct  # one-pixel forward projection: a lattice of holes
    assert cov_full >= 0.99, cov_full
    hit = b.depth_mm > 0
    np.testing.assert_array_equal(a.depth_mm[hit], b.depth_mm[hit])
    np.testing.assert_array_equal(a.source_index[hit], b.source_index[hit])
    # filled pixels carry a neighbour's depth: close to the wall's true Z there
    filled = (a.depth_mm > 0) & ~hit & region
    inv = ext.inverse()
    rays = rgb.pixel_rays()[filled]
    dirs = np.concatenate([rays, np.ones((rays.shape[0], 1))], -1) @ inv.R.T
    th = np.radians(tilt_deg)
    n = np.array([np.sin(th), 0.0, np.cos(th)])
    o = inv.t * 1000.0
    z_true = (dist_mm - n @ o) / (dirs @ n)  # ray parameter = Z in the RGB frame (mm)
    rel = np.abs(a.depth_mm[filled] - z_true) / z_true
    assert np.mean(rel < 0.01) > 0.999
    # footprints do not spread beyond what the depth covers (by more than ~1 px)
    grown = cv2.dilate(region.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert not np.any((a.depth_mm > 0) & ~grown)


@pytest.mark.parametrize('rig_name,tilt_deg,dist_mm', [
    ('d435', 30.0, 600.0), ('d435', 0.0, 120.0), ('d435', -40.0, 150.0),
    ('paper', 20.0, 400.0), ('paper', 0.0, 110.0)])
def test_footprints_search_only_as_far_as_this_frame_can_reach(monkeypatch, rig_name, tilt_deg,
                                                               dist_mm):
    """The footprint pass looks for candidates only as far from each hole as the frame's
    nearest depth lets a footprint reach (1 px at face distances): the same output, bit for
    bit, as searching the global reach, also close up (100-150 mm) where footprints grow."""
    from stereofas_ros.align.holes import Footprints

    if rig_name == 'd435':
        ir, rgb, ext = d435_like()
    else:
        rig = default_rig()
        ir, rgb, ext = rig.ir, rig.rgb, rig.T_rgb_from_ir
    depth = np.rint(wall_depth(ir, tilt_deg, dist_mm)).astype(np.uint16)
    depth[depth > 4000] = 0
    depth[100:140, 200:260] = 0  # a hole in the data
    local = DepthToColor(ir, rgb, ext).align(depth)
    assert DepthToColor(ir, rgb, ext)._footprints._reach_at(depth.ravel()) >= 1
    monkeypatch.setattr(Footprints, '_reach_at', lambda self, d: self.reach)
    whole = DepthToColor(ir, rgb, ext).align(depth)
    np.testing.assert_array_equal(local.depth_mm, whole.depth_mm)
    np.testing.assert_array_equal(local.source_index, whole.source_index)
    assert np.mean(local.depth_mm > 0) > 0.2


def test_rgb_coarser_than_depth_needs_no_footprints():
    """RGB coarser than depth (f 520 vs 560, the module's nominal numbers): no footprint can
    reach beyond its direct hit, so the footprint pass is skipped and fill on / off give
    identical output."""
    rig = default_rig()
    ir = CameraModel(Intrinsics(560.0, 560.0, 319.5, 199.5, 640, 400), name='ir')
    rgb = replace(rig.rgb, intrinsics=Intrinsics(520.0, 520.0, 319.5, 239.5, 640, 480))
    ext = Extrinsics.create(np.eye(3), rig.T_rgb_from_ir.t)
    on, off = DepthToColor(ir, rgb, ext), DepthToColor(ir, rgb, ext, NO_FILL)
    assert on.footprint_fraction == 0.0
    d = SyntheticCamera(Rig(ir, rgb, ext, rig.projector), SCENES['live_0.3m']).render(5)
    np.testing.assert_array_equal(on.align_depth(d.depth_ir_mm), off.align_depth(d.depth_ir_mm))


def test_the_paper_rig_needs_footprints_where_rgb_is_as_fine_as_depth():
    """The paper's rig: equal fx (Table 3 repeats Table 2's fu), so some RGB pixels between
    direct hits are covered by footprints only; the fill adds them and keeps every direct hit."""
    assert aligner().footprint_fraction > 0.0
    d = frame('live_0.3m').depth_ir_mm
    on, off = aligner().align_depth(d), aligner(fill=False).align_depth(d)
    np.testing.assert_array_equal(on[off > 0], off[off > 0])
    assert 0.0 < np.mean((on > 0) & (off == 0)) < 0.05


def test_real_holes_stay_unless_hole_filling_is_on():
    ir, rgb, ext = d435_like()
    depth = np.rint(wall_depth(ir, 10.0, 900.0)).astype(np.uint16)
    depth[200:204, 300:303] = 0  # a small hole (no measurement)
    depth[:, :40] = 0  # a large one
    region = covered_by_depth(ir, rgb, ext, 10.0, 900.0)
    a = DepthToColor(ir, rgb, ext).align(depth)
    filled = DepthToColor(ir, rgb, ext, D2COptions(hole_fill_max_area=200)).align(depth)
    small = (a.depth_mm == 0) & region
    small_labels = cv2.connectedComponentsWithStats(small.astype(np.uint8), connectivity=4)
    areas = small_labels[2][1:, cv2.CC_STAT_AREA]
    assert 10 <= sorted(areas)[-2] <= 200  # the small hole survives the footprints...
    assert sorted(areas)[-1] > 10000  # ...and so does the big one
    n_small = int(sorted(areas)[-2])
    still = (filled.depth_mm == 0) & region
    assert still.sum() == small.sum() - n_small  # only the small one is filled
    hit = a.depth_mm > 0
    np.testing.assert_array_equal(filled.depth_mm[hit], a.depth_mm[hit])
    newly = (filled.depth_mm > 0) & ~hit
    assert np.all(np.abs(filled.depth_mm[newly].astype(int) - 900) < 60)
    ir_img = np.arange(640 * 480, dtype=np.float32).reshape(480, 640)
    assert np.all(filled.image(ir_img)[newly] > 0)  # IR follows the same mapping
    with pytest.raises(ConfigError):
        D2COptions(hole_fill_max_area=-1).validate()


# ----------------------------------------------------------------- images and clouds

def test_images_of_any_type_follow_the_depth_mapping():
    f = frame('live_0.5m')
    al = aligner()
    a = al.align(f.depth_ir_mm)
    h, w = f.ir.shape
    lin = np.arange(h * w, dtype=np.int64).reshape(h, w)
    for img in (lin.astype(np.float32), lin.astype(np.int32), np.stack([lin, -lin], -1)):
        out = al.align_image(img, a)
        assert out.dtype == img.dtype and out.shape == (480, 640) + img.shape[2:]
        valid = a.source_index >= 0
        np.testing.assert_array_equal(out[valid][..., 0] if out.ndim == 3 else out[valid],
                                      a.source_index[valid])
        assert np.all(out[~valid] == 0)
    ir16 = f.ir.astype(np.uint16) * 256
    np.testing.assert_array_equal(register_image(ir16, a.source_index) >> 8,
                                  al.align_image(f.ir))
    nan_fill = al.align_image(f.ir.astype(np.float32), fill=np.nan)
    assert np.all(np.isnan(nan_fill[~(a.source_index >= 0)]))


def test_make_rgbi():
    rgb = np.zeros((3, 4, 3), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 10, 20, 30
    ir8 = np.full((3, 4), 200, np.uint8)
    out = make_rgbi(rgb, ir8)
    assert out.dtype == np.uint8 and out.shape == (3, 4, 4)
    assert out[0, 0].tolist() == [10, 20, 30, 200]
    ir16 = np.full((3, 4), 200 * 256 + 255, np.uint16)
    assert make_rgbi(rgb, ir16)[..., 3].max() == 200
    assert make_rgbi(rgb, np.full((3, 4), 1023, np.uint16), ir_bits=10)[0, 0, 3] == 255
    with pytest.raises(ImageFormatError, match='RGB size'):
        make_rgbi(rgb, ir8[:2])
    with pytest.raises(ImageFormatError, match='uint8'):
        make_rgbi(rgb.astype(np.float32), ir8)
    with pytest.raises(ImageFormatError):
        make_rgbi(rgb, ir8.astype(np.float32))


def test_point_cloud_unprojects_with_the_rgb_model():
    rig = default_rig()
    f = frame('live_0.5m')
    al = aligner()
    a = al.align(f.depth_ir_mm)
    pts = al.point_cloud(a)
    assert pts.dtype == np.float32 and pts.shape == (480, 640, 3)
    invalid = a.depth_mm == 0
    assert np.all(np.isnan(pts[invalid])) and not np.any(np.isnan(pts[~invalid]))
    np.testing.assert_allclose(pts[..., 2][~invalid], a.depth_mm[~invalid] / 1000.0, rtol=1e-6)
    rows, cols = np.nonzero(~invalid)
    sel = slice(None, None, 997)
    uv = rig.rgb.project(pts[rows[sel], cols[sel]].astype(np.float64))
    np.testing.assert_allclose(uv, np.stack([cols[sel], rows[sel]], -1), atol=2e-3)
    with pytest.raises(ImageFormatError):
        point_cloud(a.depth_mm[:10], rig.rgb)


def test_pack_point_cloud_layout():
    pts = np.array([[[0.1, -0.2, 0.5], [np.nan, np.nan, np.nan]]], np.float32)
    rgb = np.array([[[255, 128, 1], [0, 0, 0]]], np.uint8)
    ir = np.array([[77, 0]], np.uint8)
    cloud = pack_point_cloud(pts, rgb, ir)
    assert cloud.shape == (1, 2) and cloud.dtype == CLOUD_DTYPE
    assert CLOUD_DTYPE.itemsize == POINT_STEP == 20
    assert [(f.name, f.offset, f.datatype, f.count) for f in POINT_FIELDS] == [
        ('x', 0, 7, 1), ('y', 4, 7, 1), ('z', 8, 7, 1), ('rgb', 12, 7, 1), ('ir', 16, 7, 1)]
    raw = cloud.tobytes()
    assert len(raw) == 2 * 20
    first = np.frombuffer(raw[:20], np.float32)
    np.testing.assert_allclose(first[:3], [0.1, -0.2, 0.5])
    assert np.frombuffer(raw[12:16], np.uint32)[0] == (255 << 16) | (128 << 8) | 1
    assert first[4] == 77.0
    assert pack_rgb(rgb).view(np.uint32)[0, 0] == 0xFF8001
    with pytest.raises(ImageFormatError):
        pack_point_cloud(pts, rgb[:, :1], ir)


# ----------------------------------------------------------------------- calibration

def test_matches_tells_when_to_rebuild():
    rig = default_rig()
    al = aligner()
    assert al.matches(rig.ir, rig.rgb, rig.T_rgb_from_ir)
    moved = Extrinsics.create(rig.T_rgb_from_ir.R, rig.T_rgb_from_ir.t + [0.001, 0, 0])
    assert not al.matches(rig.ir, rig.rgb, moved)
    assert not al.matches(rig.ir, rig.rgb.scaled(320, 240), rig.T_rgb_from_ir)
    assert not al.matches(rig.ir, rig.rgb, rig.T_rgb_from_ir, NO_FILL)
    rebuilt = DepthToColor(rig.ir, rig.rgb, moved)
    d = frame('live_0.5m').depth_ir_mm
    shift = np.mean(rebuilt.align_depth(d) != al.align_depth(d))
    assert shift > 0.01  # 1 mm of baseline moves the aligned depth


def test_bad_depth_input():
    al = aligner()
    with pytest.raises(ImageFormatError, match=r'\(400, 640\).*got uint16 \(480, 640\)'):
        al.align(np.zeros((480, 640), np.uint16))
    with pytest.raises(ImageFormatError, match='got float32'):
        al.align(np.zeros((400, 640), np.float32))
    with pytest.raises(ImageFormatError, match='IR frame'):
        al.align_image(np.zeros((480, 640), np.uint8), al.align(np.zeros((400, 640), np.uint16)))
    with pytest.raises(ImageFormatError, match='aligned first'):
        DepthToColor(*d435_like()).align_image(np.zeros((480, 640), np.uint8))


@pytest.mark.parametrize('which,bad,match', [
    ('ir', Intrinsics(0.0, 560.0, 319.5, 199.5, 640, 400), 'IR camera.*positive focal'),
    ('ir', Intrinsics(560.0, 560.0, float('nan'), 199.5, 640, 400), 'IR camera.*finite'),
    ('rgb', Intrinsics(520.0, 0.0, 319.5, 239.5, 640, 480), 'RGB camera.*positive focal'),
    ('rgb', Intrinsics(float('nan'), 520.0, 319.5, 239.5, 640, 480), 'RGB camera.*finite'),
])
def test_bad_intrinsics(which, bad, match):
    rig = default_rig()
    ir = replace(rig.ir, intrinsics=bad) if which == 'ir' else rig.ir
    rgb = replace(rig.rgb, intrinsics=bad) if which == 'rgb' else rig.rgb
    with pytest.raises(CalibrationError, match=match):
        DepthToColor(ir, rgb, rig.T_rgb_from_ir)


@pytest.mark.parametrize('rotation,translation,match', [
    ((1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.1), (0.0, 0, 0), 'T_rgb_from_ir.*rotation matrix'),
    ((1.0, 0, 0, 0, -1.0, 0, 0, 0, 1.0), (0.0, 0, 0), 'T_rgb_from_ir.*det R'),
    ((1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0), (0.0, float('nan'), 0), 'T_rgb_from_ir.*finite'),
    ((float('nan'), 0, 0, 0, 1.0, 0, 0, 0, 1.0), (0.0, 0, 0), 'T_rgb_from_ir.*finite'),
])
def test_bad_extrinsics(rotation, translation, match):
    rig = default_rig()
    with pytest.raises(CalibrationError, match=match):
        DepthToColor(rig.ir, rig.rgb, Extrinsics(rotation, translation))


def test_non_invertible_distortion_is_rejected():
    rig = default_rig()
    wild = replace(rig.ir, distortion=Distortion.create('plumb_bob', [-2.0, 5.0, 0, 0, -9.0]))
    with pytest.raises(CalibrationError, match='invertible'):
        DepthToColor(wild, rig.rgb, rig.T_rgb_from_ir)


def test_absurd_depths_are_dropped_not_wrapped():
    al = aligner()
    assert not al.align_depth(np.full((400, 640), 1, np.uint16)).any()  # Z_rgb < 0.5 mm
    far = al.align_depth(np.full((400, 640), 65535, np.uint16))
    assert np.all((far == 0) | (far > 65000))


def test_core_imports_no_ros():
    code = ('import sys; import stereofas_ros.align.d2c, stereofas_ros.pipeline.sync; '
            'bad = [m for m in sys.modules if m == "rclpy" or m.endswith("_msgs")]; '
            'print(bad); sys.exit(1 if bad else 0)')
    res = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stdout + res.stderr
