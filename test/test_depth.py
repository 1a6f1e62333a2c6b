"""Speckle depth: monocular matcher, binocular mode, depth calibration, bad inputs.

Ground truth comes from the synthetic camera (its depth and disparity per pixel) or from
image pairs warped here with a known disparity field. Acceptance (issue 3): over the face
region, at 0.3, 0.5 and 1.0 m and for every material, >= 98 % of pixels valid and within 1 %
of the true depth, and disparity RMSE <= 0.3 px over the valid face pixels. "Face region" is
the presentation mask eroded by one block size (11 px: a band one matching window wide along
the outline, where windows straddle the occlusion edge, is left out).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from stereofas_ros.camera import Projector, default_rig_dir, load_projector, load_rig
from stereofas_ros.depth import (
    BinocularDepth,
    MatcherConfig,
    SpeckleDepth,
    build_reference,
    calibrate_projector,
    depth_from_disparity,
    depth_from_disparity_binocular,
    depth_to_mm,
    disparity_from_depth,
    load_reference_png,
    save_projector_calibration,
)
from stereofas_ros.errors import CalibrationError, ConfigError, ImageFormatError
from stereofas_ros.sources import (
    Material,
    SceneKind,
    SyntheticCamera,
    SyntheticConfig,
    load_pattern,
)

DATA = Path(__file__).resolve().parent / 'data'
KINECT = str(DATA / 'kinect_pattern.png')
DISTANCES = (0.3, 0.5, 1.0)
FRAME = 5  # a frame with some head motion
ERODE = 2 * MatcherConfig().block_size + 1  # kernel side: removes a band 11 px (a block) wide


@pytest.fixture(scope='module')
def rig():
    return load_rig(default_rig_dir())


def _render(rig, material: Material, distance: float, pattern: str):
    cam = SyntheticCamera(rig, SyntheticConfig(material=material, distance_m=distance,
                                               pattern=pattern))
    return cam, cam.render(FRAME), cam.reference_image()


def accuracy(rig, frame, result) -> tuple[float, float, float, int]:
    """(fraction valid, fraction valid and within 1 % of true depth, disparity RMSE over
    valid pixels, pixel count) over the eroded face region."""
    mask = cv2.erode(frame.face_mask.astype(np.uint8),
                     np.ones((ERODE, ERODE), np.uint8)).astype(bool)
    z_true = frame.depth_ir.astype(np.float64)
    z = result.depth_mm.astype(np.float64) / 1000.0
    ok = result.valid & (np.abs(z - z_true) <= 0.01 * z_true)
    err = (result.disparity - frame.disparity)[mask & result.valid]
    rmse = float(np.sqrt(np.mean(err.astype(np.float64) ** 2))) if err.size else np.inf
    return float(result.valid[mask].mean()), float(ok[mask].mean()), rmse, int(mask.sum())


def min_face_pixels(rig) -> int:
    """The floor on the eroded face's pixel count: 3000 px on the nominal rig this test was
    written for (fx = fy = 560 at 640x400), scaled by the face's image area, fx fy / 560^2
    (the paper's IR camera, fx 452.9, fy 475.6, gives ~2060: the face at 1.0 m covers
    2143 px after the erosion). A rig constant, not a tolerance: it checks that the face is
    in view at all."""
    k = rig.ir.intrinsics
    return int(3000 * k.fx * k.fy / 560.0 ** 2)


def _case_id(p) -> str:
    return f'{p[0].value}-{p[1]}m'


@pytest.mark.parametrize('case', [(m, z) for m in Material for z in DISTANCES], ids=_case_id)
def test_accuracy_astra_pattern(rig, case):
    material, distance = case
    cam, frame, ref = _render(rig, material, distance, 'astra')
    matcher = SpeckleDepth(rig.ir, rig.projector, ref)
    valid, ok, rmse, n = accuracy(rig, frame, matcher.compute(frame.speckle))
    assert n > min_face_pixels(rig)
    assert valid >= 0.98 and ok >= 0.98, (valid, ok)
    assert rmse <= 0.3, rmse


@pytest.mark.parametrize('case', [(m, z) for m in Material for z in DISTANCES], ids=_case_id)
def test_accuracy_kinect_pattern(rig, case):
    """A second real IR pattern (Kinect v1, MIT, test/data) as the projected pattern."""
    material, distance = case
    cam, frame, ref = _render(rig, material, distance, KINECT)
    matcher = SpeckleDepth(rig.ir, rig.projector, ref)
    valid, ok, rmse, n = accuracy(rig, frame, matcher.compute(frame.speckle))
    assert n > min_face_pixels(rig)
    assert valid >= 0.98 and ok >= 0.98, (valid, ok)
    assert rmse <= 0.3, rmse


def test_uint8_reference_and_uint16_speckle_are_accepted(rig):
    cam, frame, ref = _render(rig, Material.PRINT, 0.5, 'astra')
    # the rig's focal length (this test had the nominal rig's 560 px written in)
    a = SpeckleDepth(rig.ir, rig.projector, np.clip(ref // 128, 0, 255).astype(np.uint8))
    b = SpeckleDepth(rig.ir, rig.projector, ref)
    ra = a.compute(frame.speckle)
    rb = b.compute(frame.speckle.astype(np.uint16) * 256)
    assert accuracy(rig, frame, ra)[1] >= 0.98
    assert accuracy(rig, frame, rb)[1] >= 0.98


def test_wall_at_z0_and_farther_gives_negative_disparity(rig):
    """Both sides of the reference plane: a wall at 1.2 m (d < 0) and at 0.4 m (d > 0)."""
    for z, sign in ((1.2, -1), (0.4, 1)):
        cam = SyntheticCamera(rig, SyntheticConfig(scene=SceneKind.PLANE, distance_m=z))
        frame = cam.render(0)
        res = SpeckleDepth(rig.ir, rig.projector, cam.reference_image()).compute(frame.speckle)
        d = np.nanmedian(res.disparity)
        assert np.sign(d) == sign
        assert abs(np.median(res.depth_mm[res.valid]) - z * 1000) <= 0.005 * z * 1000
        assert res.valid.mean() > 0.8


def test_threads_give_the_same_result(rig):
    cam, frame, ref = _render(rig, Material.LIVE, 0.5, 'astra')
    r1 = SpeckleDepth(rig.ir, rig.projector, ref).compute(frame.speckle)
    r2 = SpeckleDepth(rig.ir, rig.projector, ref, MatcherConfig(threads=2)).compute(
        frame.speckle)
    both = r1.valid & r2.valid
    assert both.mean() > 0.9 * r1.valid.mean()
    assert np.nanmax(np.abs(r1.disparity[both] - r2.disparity[both])) < 0.05
    assert accuracy(rig, frame, r2)[1] >= 0.98


def test_left_right_check_rejects_the_projector_shadow(rig):
    """Background pixels left of a near face see reference columns that the face claims too
    (the synthetic camera draws no projector shadow, so they show a duplicate of the dots):
    the left-right (ordering) check must reject them, and only with it on."""
    cam, frame, ref = _render(rig, Material.PRINT, 0.3, 'astra')
    h, w = frame.disparity.shape
    col = np.arange(w)[None, :] - frame.disparity  # true reference column of every pixel
    face_col = np.where(frame.face_mask, col, np.inf)
    nearest_right = np.minimum.accumulate(face_col[:, ::-1], axis=1)[:, ::-1]
    shadow = ~frame.face_mask & (col > nearest_right + 2.0)
    shadow[:, :120] = False  # keep to the band next to the sheet
    assert shadow.sum() > 2000
    on = SpeckleDepth(rig.ir, rig.projector, ref).compute(frame.speckle)
    off = SpeckleDepth(rig.ir, rig.projector, ref, MatcherConfig(lr_check=-1)).compute(
        frame.speckle)
    # Without the check a good part of them is taken as background; the check rejects
    # nearly all of those.
    assert (off.valid & shadow).sum() > 1000
    assert (on.valid & shadow).sum() < 0.15 * (off.valid & shadow).sum()
    assert on.valid[shadow].mean() < 0.1
    assert accuracy(rig, frame, on)[1] >= 0.98


def test_negative_baseline_projector_on_the_other_side(rig):
    """b < 0: nearer surfaces have d < 0; the ordering check is mirrored."""
    neg = replace(rig, projector=Projector(-rig.projector.baseline_m, rig.projector.z0_m))
    cam = SyntheticCamera(neg, SyntheticConfig(material=Material.LIVE, distance_m=0.5))
    frame = cam.render(FRAME)
    assert np.median(frame.disparity[frame.face_mask]) < 0
    cfg = MatcherConfig(min_disparity=-64, num_disparities=96)
    res = SpeckleDepth(neg.ir, neg.projector, cam.reference_image(), cfg).compute(frame.speckle)
    valid, ok, rmse, _ = accuracy(neg, frame, res)
    assert ok >= 0.98 and rmse <= 0.3


# ------------------------------------------------------------------------------ binocular

def _binocular_pair(seed: int = 3):
    """A rectified pair: right = a real speckle pattern with noise, left(u) = right(u - d)."""
    h, w = 400, 640
    pat = load_pattern(KINECT, w, h)  # the Astra image has an unlit band at its right edge
    rng = np.random.default_rng(seed)
    right = np.clip(40 + 150 * pat + rng.normal(0, 1, pat.shape), 0, 255).astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    disp = (24.0 + 8.0 * np.sin(xx / 90.0) * np.cos(yy / 70.0)
            + 6.0 * np.exp(-((xx - 320) ** 2 + (yy - 200) ** 2) / (2 * 60.0 ** 2)))
    left = cv2.remap(right, xx - disp, yy, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    left = left + rng.normal(0, 1, left.shape).astype(np.float32)
    to8 = lambda x: np.clip(x + 0.5, 0, 255).astype(np.uint8)  # noqa: E731
    return to8(left), to8(right), disp.astype(np.float32)


def test_binocular_known_disparity():
    left, right, disp = _binocular_pair()
    fx, baseline = 560.0, 0.05
    res = BinocularDepth(fx, baseline).compute(left, right)
    inner = np.zeros(disp.shape, bool)
    inner[12:-12, 64 + 12:-12] = True  # pixels whose right match lies inside the image
    within = res.valid & (np.abs(res.disparity - disp) <= 1.0)
    assert within[inner].mean() >= 0.98, within[inner].mean()
    z_true = fx * baseline / disp
    z = res.depth_mm / 1000.0
    good = res.valid & inner
    assert np.median(np.abs(z[good] - z_true[good]) / z_true[good]) < 0.005


def test_binocular_doffs_and_size_mismatch():
    z = depth_from_disparity_binocular(np.array([10.0, 20.0, np.nan, -5.0]), 500.0, 0.1, 5.0)
    np.testing.assert_allclose(z, [50.0 / 15.0, 50.0 / 25.0, 0.0, 0.0])
    left, right, _ = _binocular_pair()
    with pytest.raises(ImageFormatError, match='expected'):
        BinocularDepth(560.0, 0.05).compute(left, right[:-2])


# ------------------------------------------------------------------------ calibration

def test_calibration_recovers_fb_and_z0(rig):
    walls = {}
    for z in (0.4, 0.6, 0.9):
        cam = SyntheticCamera(rig, SyntheticConfig(scene=SceneKind.PLANE, distance_m=z))
        walls[z] = cam.render(0).speckle
    reference = cam.reference_image()
    true_fb = cam.fb
    wrong = Projector(baseline_m=0.045, z0_m=0.55, reference='reference.png')
    cal = calibrate_projector([(img, z) for z, img in walls.items()], reference,
                              rig.ir.intrinsics.fx, wrong)
    assert abs(cal.fb - true_fb) / true_fb < 0.005, (cal.fb, true_fb)
    assert abs(cal.z0_m - rig.projector.z0_m) < 0.002, cal.z0_m
    assert abs(cal.baseline_m - rig.projector.baseline_m) / rig.projector.baseline_m < 0.005
    assert cal.rms_px < 0.1
    assert len(cal.residuals_px) == 3
    assert cal.projector.reference == 'reference.png'


def test_calibration_needs_two_distances(rig):
    cam = SyntheticCamera(rig, SyntheticConfig(scene=SceneKind.PLANE, distance_m=0.5))
    img = cam.render(0).speckle
    with pytest.raises(CalibrationError, match='expected at least 2'):
        calibrate_projector([(img, 0.5)], cam.reference_image(), 560.0, rig.projector)
    with pytest.raises(CalibrationError, match='two different distances'):
        calibrate_projector([(img, 0.5), (img, 0.5)], cam.reference_image(), 560.0,
                            rig.projector)


def test_build_reference_averages_frames(rig):
    cam = SyntheticCamera(rig, SyntheticConfig(scene=SceneKind.PLANE,
                                               distance_m=rig.projector.z0_m, noise_dn=2.0))
    frames = [cam.render(i).speckle for i in range(16)]
    ref = build_reference(frames)
    assert ref.dtype == np.uint16 and ref.shape == frames[0].shape
    truth = cam.reference_image().astype(np.float64) / 128.0  # both are DN x 128
    err = np.abs(ref.astype(np.float64) / 128.0 - truth)
    assert np.median(err) < 0.5  # DN: averaging 16 frames of 2 DN noise
    assert np.median(np.abs(frames[0].astype(np.float64) - truth)) > np.median(err)
    with pytest.raises(ImageFormatError):
        build_reference([frames[0], frames[1][:-1]])
    with pytest.raises(CalibrationError):
        build_reference([])


def test_save_projector_calibration_round_trip(tmp_path, rig):
    cam = SyntheticCamera(rig, SyntheticConfig(scene=SceneKind.PLANE, distance_m=0.6))
    ref = cam.reference_image()
    yaml_path = tmp_path / 'projector.yaml'
    proj = save_projector_calibration(yaml_path, Projector(0.0401, 0.601), ref)
    loaded = load_projector(yaml_path)
    assert loaded.baseline_m == pytest.approx(0.0401)
    assert loaded.z0_m == pytest.approx(0.601)
    assert Path(loaded.reference) == tmp_path / 'reference.png'
    assert proj.reference == 'reference.png'
    np.testing.assert_array_equal(load_reference_png(loaded.reference), ref)
    # a second write keeps the previous files as .bak and leaves no temporary files
    save_projector_calibration(yaml_path, Projector(0.0402, 0.602), ref // 2)
    assert (tmp_path / 'projector.yaml.bak').is_file()
    assert (tmp_path / 'reference.png.bak').is_file()
    np.testing.assert_array_equal(load_reference_png(tmp_path / 'reference.png.bak'), ref)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith('.tmp')]


# ------------------------------------------------------------------------ conversions

def test_depth_disparity_round_trip():
    z = np.array([0.25, 0.6, 1.0, 3.0])
    d = disparity_from_depth(z, 560.0, 0.04, 0.6)
    np.testing.assert_allclose(d, 22.4 * (1 / z - 1 / 0.6))
    np.testing.assert_allclose(depth_from_disparity(d, 560.0, 0.04, 0.6), z)
    assert d[1] == pytest.approx(0.0) and d[0] > 0 > d[2]
    out = depth_from_disparity(np.array([np.nan, np.inf, -22.4 / 0.6 - 1]), 560.0, 0.04, 0.6)
    np.testing.assert_array_equal(out, [0.0, 0.0, 0.0])
    assert np.isnan(disparity_from_depth(np.array([0.0]), 560.0, 0.04, 0.6))[0]
    # the projector on the other side is a negative baseline: d flips sign
    np.testing.assert_allclose(disparity_from_depth(z, 560.0, -0.04, 0.6), -d)
    mm = depth_to_mm(np.array([0.5, 0.1, 7.0, np.nan, 70.0]), 0.15, 6.0)
    np.testing.assert_array_equal(mm, [500, 0, 0, 0, 0])
    with pytest.raises(ConfigError, match='expected'):
        depth_from_disparity(1.0, 560.0, 0.0, 0.6)


def test_depth_from_disparity_float32_path():
    """The matcher's path (float32 into ``out``, millimetres) agrees with the float64 one to
    float32 rounding, and gives 0 where there is no positive finite depth."""
    d = np.array([[-20.0, -5.0, 0.0, 5.0, 40.0, np.nan, np.inf, -22.4 / 0.6 - 1]], np.float32)
    out = np.empty_like(d)
    z = depth_from_disparity(d, 560.0, 0.04, 0.6, scale=1000.0, out=out)
    assert z is out and z.dtype == np.float32
    ref = depth_from_disparity(d, 560.0, 0.04, 0.6) * 1000.0
    np.testing.assert_allclose(z, ref, rtol=2e-6)
    np.testing.assert_array_equal(z[0, 5:], [0.0, 0.0, 0.0])
    with pytest.raises(ImageFormatError, match='expected a float32 disparity'):
        depth_from_disparity(d.astype(np.float64), 560.0, 0.04, 0.6, out=out)
    with pytest.raises(ImageFormatError, match='expected a float32 disparity'):
        depth_from_disparity(d, 560.0, 0.04, 0.6, out=out[:, :3])


# ------------------------------------------------------------------------- bad inputs

@pytest.fixture(scope='module')
def live_matcher(rig):
    cam, frame, ref = _render(rig, Material.LIVE, 0.5, 'astra')
    return SpeckleDepth(rig.ir, rig.projector, ref), frame


def test_size_mismatch_and_wrong_dtype_raise(live_matcher):
    matcher, frame = live_matcher
    with pytest.raises(ImageFormatError, match='expected an image of 640x400'):
        matcher.compute(frame.speckle[:, :-8])
    with pytest.raises(ImageFormatError, match='expected a uint8 or uint16'):
        matcher.compute(frame.speckle.astype(np.float32))
    with pytest.raises(ImageFormatError, match='expected a uint8 or uint16'):
        matcher.compute(frame.speckle.astype(np.int16))
    with pytest.raises(ImageFormatError, match='2-D'):
        matcher.compute(np.dstack([frame.speckle] * 3))
    with pytest.raises(ImageFormatError, match='2-D'):
        SpeckleDepth(560.0, Projector(0.04, 0.6), np.zeros((4, 400, 640), np.uint16))


def test_all_dark_frame_is_all_invalid(live_matcher):
    matcher, frame = live_matcher
    for img in (np.zeros_like(frame.speckle), np.full_like(frame.speckle, 3),
                np.zeros(frame.speckle.shape, np.uint16)):
        res = matcher.compute(img)
        assert res.depth_mm.dtype == np.uint16 and res.depth_mm.shape == img.shape
        assert not res.depth_mm.any()
        assert np.isnan(res.disparity).all()
        assert not res.valid.any()


@pytest.mark.parametrize('bad', [
    {'block_size': 4}, {'block_size': 33}, {'num_disparities': 40}, {'num_disparities': 0},
    {'min_disparity': -33}, {'uniqueness_ratio': -1}, {'texture_threshold': -1.0},
    {'speckle_range': 0.0}, {'lr_check': -2.0}, {'prefilter': 'sobel'},
    {'min_depth_m': 2.0, 'max_depth_m': 1.0}, {'threads': 0}, {'max_residual': float('nan')},
])
def test_matcher_config_validation(bad):
    cfg = MatcherConfig(**bad)
    with pytest.raises(ConfigError, match='expected'):
        cfg.validate()
    with pytest.raises(ConfigError):
        SpeckleDepth(560.0, Projector(0.04, 0.6), np.zeros((400, 640), np.uint8), cfg)


def test_default_config_is_valid():
    cfg = MatcherConfig()
    cfg.validate()
    assert cfg.min_disparity < 0 < cfg.max_disparity  # both sides of the reference plane


# ------------------------------------------------------------- speed-related invariants

def test_a_result_is_not_overwritten_by_the_next_frame(rig):
    """The matcher reuses its work arrays from frame to frame: what it returns must not be
    among them."""
    cam, frame, ref = _render(rig, Material.LIVE, 0.5, 'astra')
    other = SyntheticCamera(rig, SyntheticConfig(material=Material.PRINT, distance_m=0.3,
                                                 pattern='astra')).render(FRAME)
    matcher = SpeckleDepth(rig.ir, rig.projector, ref)
    first = matcher.compute(frame.speckle)
    kept = [a.copy() for a in (first.depth_mm, first.disparity, first.valid)]
    second = matcher.compute(other.speckle)
    for a, b in zip((first.depth_mm, first.disparity, first.valid), kept, strict=True):
        np.testing.assert_array_equal(a, b)
    for a, b in zip((first.depth_mm, first.disparity, first.valid),
                    (second.depth_mm, second.disparity, second.valid), strict=True):
        assert not np.shares_memory(a, b)
    assert accuracy(rig, frame, first)[1] >= 0.98


def test_full_sensor_resolution_and_threads(rig):
    """1280x800 (the coarse search then runs at quarter resolution): accurate, and bands in
    threads give the same result."""
    big = rig.at_resolution((1280, 800), (1280, 960))
    cam = SyntheticCamera(big, SyntheticConfig(material=Material.LIVE, distance_m=0.5))
    frame, ref = cam.render(FRAME), cam.reference_image()
    cfg = MatcherConfig(min_disparity=-64, num_disparities=192)
    r1 = SpeckleDepth(big.ir, big.projector, ref, cfg).compute(frame.speckle)
    r3 = SpeckleDepth(big.ir, big.projector, ref, replace(cfg, threads=3)).compute(
        frame.speckle)
    assert np.mean(r1.valid == r3.valid) > 0.999
    both = r1.valid & r3.valid
    assert np.max(np.abs(r1.disparity[both] - r3.disparity[both])) < 1e-3
    valid, ok, rmse, n = accuracy(big, frame, r1)
    assert n > 10000
    assert ok >= 0.98 and rmse <= 0.3, (ok, rmse)
