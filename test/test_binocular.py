"""Binocular mode by semi-global matching (depth/binocular.py) against OpenCV's SGBM with
the common settings, computed in the same test: on a generated rectified pair of known
disparity (test/stereo_pairs.py) and on the real Middlebury 2014 Motorcycle pair that
scikit-image ships. Ours must be at least as dense with no more bad pixels."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from stereo_pairs import (
    BOX,
    BOX_COLS,
    BOX_ROWS,
    PLANE_COLS,
    PLANE_ROWS,
    common_sgbm,
    motorcycle,
    scores,
    textured_pair,
)

from stereofas_ros.depth import (
    BinocularDepth,
    MatcherConfig,
    match_disparity,
    prepare_image,
    sgbm_disparity,
)
from stereofas_ros.errors import ConfigError

CONFIG = MatcherConfig(block_size=5, min_disparity=0, num_disparities=64)


@pytest.fixture(scope='module')
def pair():
    return textured_pair(seed=0)


@pytest.mark.parametrize('seed', [0, 1])
def test_denser_than_sgbm_with_fewer_bad_pixels(seed):
    left, right, truth = textured_pair(seed)
    ours = scores(sgbm_disparity(left, right, CONFIG)[0], truth)
    sgbm = scores(common_sgbm(left, right, CONFIG.num_disparities), truth)
    assert ours.density >= sgbm.density and ours.density > 0.95, (ours, sgbm)
    assert ours.bad1 <= sgbm.bad1 and ours.bad2 <= sgbm.bad2, (ours, sgbm)


def test_subpixel_accuracy(pair):
    left, right, truth = pair
    refined = sgbm_disparity(left, right, CONFIG)[0]
    parabola = sgbm_disparity(left, right, replace(CONFIG, subpixel=False))[0]

    def rms(d, rows, cols):
        err = (d - truth)[rows, cols]
        assert np.isfinite(err).mean() > 0.99
        return float(np.sqrt(np.nanmean(err ** 2)))

    assert BOX[4] % 1 > 0.5  # the box sits between whole pixels, where SGBM's parabola errs
    for rows, cols in ((PLANE_ROWS, PLANE_COLS), (BOX_ROWS, BOX_COLS)):
        assert rms(refined, rows, cols) < 0.1
    assert rms(parabola, BOX_ROWS, BOX_COLS) > 0.15  # what the refinement removes


def test_left_right_check_removes_bad_matches(pair):
    left, right, truth = pair
    checked = sgbm_disparity(left, right, CONFIG)[0]
    unchecked = sgbm_disparity(left, right, replace(CONFIG, lr_check=-1))[0]
    removed = np.isfinite(unchecked) & ~np.isfinite(checked) & np.isfinite(truth)
    assert removed.sum() > 100 and np.mean(np.abs(unchecked - truth)[removed] > 1) > 0.25
    assert scores(checked, truth).bad1 < 0.7 * scores(unchecked, truth).bad1
    # the first columns match left of the right image (into the padding): all rejected
    assert np.isnan(truth[:, :8]).all() and np.isnan(checked[:, :8]).all()


def test_uint16_views(pair):
    left, right, truth = pair
    d16, valid = sgbm_disparity(left.astype(np.uint16) * 4, right.astype(np.uint16) * 4,
                                CONFIG)  # 10-bit values
    s = scores(d16, truth)
    assert valid.dtype == bool and np.isnan(d16[~valid]).all()
    assert s.density > 0.95 and s.bad1 < 0.01, s


@pytest.mark.parametrize('scale', [1, 2])
def test_real_motorcycle_pair(scale):
    pytest.importorskip('skimage', reason='scikit-image ships the Motorcycle pair'
                        ' (requirements/test.txt)')
    left, right, truth = motorcycle(scale)
    cfg = replace(CONFIG, num_disparities=64 // scale)
    ours = scores(sgbm_disparity(left, right, cfg)[0], truth)
    sgbm = scores(common_sgbm(left, right, cfg.num_disparities), truth)
    assert ours.density >= sgbm.density, (ours, sgbm)
    assert ours.bad1 <= sgbm.bad1 and ours.bad2 <= sgbm.bad2, (ours, sgbm)


def test_depth_and_the_speckle_method(pair):
    left, right, truth = pair
    fx, baseline = 500.0, 0.05
    res = BinocularDepth(fx, baseline, config=CONFIG).compute(left, right)
    v = res.valid
    assert v.mean() > 0.9 and np.all(res.depth_mm[~v] == 0)
    z = fx * baseline / res.disparity[v]  # the depth is that of the disparity, in mm
    assert np.abs(res.depth_mm[v] - 1000.0 * z).max() <= 0.5 + 1e-3
    rel = res.depth_mm[BOX_ROWS, BOX_COLS] / 1000.0 / (fx * baseline / BOX[4]) - 1
    assert np.median(np.abs(rel)) < 0.002
    # 'speckle' runs the coarse-to-fine matcher with the right view as its reference, as it
    # did before the semi-global method came
    cfg = replace(CONFIG, binocular_method='speckle')
    old, ok = match_disparity(left, prepare_image(right, cfg, 'right image'), cfg)
    new, valid = BinocularDepth(fx, baseline, config=cfg).disparity(left, right)
    np.testing.assert_array_equal(valid, ok)
    np.testing.assert_array_equal(new, old)


def test_bad_method_is_refused_with_one_message():
    msg = "expected binocular_method in ('sgbm', 'speckle'), got 'census'"
    with pytest.raises(ConfigError) as err:
        MatcherConfig(binocular_method='census').validate()
    assert str(err.value) == msg
    with pytest.raises(ConfigError, match='census'):
        BinocularDepth(500.0, 0.05, config=MatcherConfig(binocular_method='census'))
