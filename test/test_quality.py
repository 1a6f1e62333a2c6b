"""Face box and quality figures: the detector on a real photograph (scikit-image's astronaut)
and on the synthetic face, the figures against the synthetic ground truth."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from stereofas_ros.camera import default_rig_dir, load_rig
from stereofas_ros.errors import ImageFormatError
from stereofas_ros.quality import (
    FaceBox,
    box_from_mask,
    central_half,
    crop_box,
    crop_face,
    detect_face,
    frame_quality,
    sharpness,
)
from stereofas_ros.sources import Material, SyntheticCamera, SyntheticConfig

# Eileen Collins' face in skimage.data.astronaut() (512x512), checked by hand on a 20 px grid:
# cheeks at x 178 and 268, hairline at y 70, chin at y 170.
ASTRONAUT_FACE = FaceBox(178, 70, 90, 100)


@pytest.fixture(scope='module')
def live_frame():
    cam = SyntheticCamera(load_rig(default_rig_dir()),
                          SyntheticConfig(material=Material.LIVE, distance_m=0.6))
    return cam.render(0)


def test_detector_finds_the_astronaut_face():
    from skimage import data

    box = detect_face(data.astronaut())
    assert box is not None
    assert box.iou(ASTRONAUT_FACE) >= 0.7


def test_detector_finds_the_synthetic_live_face(live_frame):
    truth = box_from_mask(live_frame.face_mask_rgb)
    box = detect_face(live_frame.rgb)
    assert truth is not None and box is not None
    assert box.iou(truth) >= 0.6
    cx, cy = box.x + box.w / 2, box.y + box.h / 2
    assert truth.x < cx < truth.x + truth.w and truth.y < cy < truth.y + truth.h


def test_no_face_in_a_blank_image():
    blank = np.full((240, 320, 3), 128, np.uint8)
    assert detect_face(blank) is None
    q = frame_quality(blank, np.zeros((240, 320), np.uint8), np.zeros((240, 320), np.uint16))
    assert not q.face_found
    assert math.isnan(q.sharpness) and math.isnan(q.distance_m)
    assert q.to_row()['box_w'] == -1


def test_figures_against_the_synthetic_ground_truth(live_frame):
    f = live_frame
    truth = box_from_mask(f.face_mask_rgb)
    assert truth is not None
    depth = f.depth_rgb_mm.copy()
    rows, cols = truth.slices()
    # Invalidate the left half of the box: valid fraction 1/2 exactly (the wall behind the
    # face is valid depth too in the ground truth).
    half = truth.w // 2
    depth[rows, truth.x:truth.x + half] = 0
    ir = f.ir_in_rgb.copy()
    ir[rows, truth.x:truth.x + half] = 255  # saturated half
    q = frame_quality(f.rgb, ir, depth, truth)
    assert q.face_found and q.box == truth
    assert q.depth_valid == pytest.approx((truth.w - half) / truth.w)
    assert q.ir_saturated == pytest.approx(half / truth.w, abs=0.01)
    core = central_half(truth).slices()
    expected_mm = np.median(depth[core][depth[core] > 0])
    assert q.distance_m == pytest.approx(expected_mm / 1000.0)
    # on the face (SyntheticConfig.distance_m: the head's apex at 0.6 m, swaying 5 mm), not
    # on the wall behind it (1.2 m)
    assert q.distance_m == pytest.approx(0.6, abs=0.03)
    assert q.rgb_mean == pytest.approx(f.rgb[rows, cols].mean() / 255.0)
    assert 0.0 <= q.rgb_clipped < 0.05


def test_detected_box_gives_the_same_distance(live_frame):
    f = live_frame
    q = frame_quality(f.rgb, f.ir_in_rgb, f.depth_rgb_mm)
    assert q.face_found
    truth = frame_quality(f.rgb, f.ir_in_rgb, f.depth_rgb_mm, box_from_mask(f.face_mask_rgb))
    assert q.distance_m == pytest.approx(truth.distance_m, abs=0.01)


def test_sharpness_falls_with_blur(live_frame):
    gray = cv2.cvtColor(live_frame.rgb, cv2.COLOR_RGB2GRAY)
    s0 = sharpness(gray)
    s1 = sharpness(cv2.GaussianBlur(gray, (0, 0), 1.5))
    s2 = sharpness(cv2.GaussianBlur(gray, (0, 0), 3.0))
    assert s0 > s1 > s2 > 0
    assert sharpness(np.full((50, 50), 7, np.uint8)) == 0.0


def test_exposure_of_known_levels():
    rgb = np.full((100, 100, 3), 51, np.uint8)
    ir = np.zeros((100, 100), np.uint16)
    ir[:, :25] = 1023  # full scale of the 10-bit sensor: saturated
    ir[:, 25:50] = 10  # <= 2 % of full scale: dark
    ir[:, 50:] = 512
    depth = np.full((100, 100), 800, np.uint16)
    q = frame_quality(rgb, ir, depth, FaceBox(0, 0, 100, 100))
    assert q.rgb_mean == pytest.approx(0.2)
    assert q.ir_saturated == pytest.approx(0.25)
    assert q.ir_dark == pytest.approx(0.25)
    assert q.ir_mean == pytest.approx((0.25 * 1023 + 0.25 * 10 + 0.5 * 512) / 1023)
    assert q.distance_m == pytest.approx(0.8)
    assert q.depth_valid == 1.0


def test_box_outside_the_image_is_clipped_or_none():
    img = np.zeros((100, 100, 3), np.uint8)
    z = np.zeros((100, 100), np.uint8)
    d = np.zeros((100, 100), np.uint16)
    q = frame_quality(img, z, d, FaceBox(90, 90, 30, 30))
    assert q.box == FaceBox(90, 90, 10, 10)
    assert q.depth_valid == 0.0 and math.isnan(q.distance_m)
    assert not frame_quality(img, z, d, FaceBox(200, 200, 10, 10)).face_found


def test_mismatched_images_are_refused():
    with pytest.raises(ImageFormatError, match='registered to the RGB'):
        frame_quality(np.zeros((10, 10, 3), np.uint8), np.zeros((5, 5), np.uint8),
                      np.zeros((10, 10), np.uint16))
    with pytest.raises(ImageFormatError, match='uint16 mm'):
        frame_quality(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 10), np.uint8),
                      np.zeros((10, 10), np.float32))


def test_face_box_geometry():
    a, b = FaceBox(0, 0, 10, 10), FaceBox(5, 0, 10, 10)
    assert a.iou(a) == 1.0
    assert a.iou(b) == pytest.approx(50 / 150)
    assert a.iou(FaceBox(20, 20, 5, 5)) == 0.0
    assert FaceBox(10, 20, 10, 30).square() == FaceBox(0, 20, 30, 30)
    mask = np.zeros((20, 20), bool)
    mask[3:7, 4:12] = True
    assert box_from_mask(mask) == FaceBox(4, 3, 8, 4)
    assert box_from_mask(np.zeros((4, 4), bool)) is None
    with pytest.raises(Exception, match='positive size'):
        FaceBox(0, 0, 0, 5)


def test_crops_are_square_fixed_size_and_zero_outside():
    img = np.arange(100 * 100, dtype=np.uint16).reshape(100, 100)
    box = FaceBox(40, 30, 20, 20)
    crop = crop_face(img, box, size=20, nearest=True, scale=1.0)
    np.testing.assert_array_equal(crop, img[30:50, 40:60])  # same size: the pixels as they are
    assert crop_box(FaceBox(10, 10, 20, 40), 1.5) == FaceBox(-10, 0, 60, 60)
    edge = crop_face(img, FaceBox(90, 90, 20, 20), size=20, nearest=True, scale=1.0)
    np.testing.assert_array_equal(edge[:10, :10], img[90:, 90:])
    assert not edge[10:].any() and not edge[:, 10:].any()  # outside the image: zero
    rgb = np.full((50, 50, 3), 200, np.uint8)
    small = crop_face(rgb, FaceBox(10, 10, 30, 30), size=16)
    assert small.shape == (16, 16, 3) and small.dtype == np.uint8 and (small == 200).all()
    assert crop_face(rgb, FaceBox(100, 100, 5, 5), size=8).shape == (8, 8, 3)
