"""Binocular benchmark: our semi-global matcher against OpenCV's SGBM with the common
settings, on every real rectified pair with ground truth that a package ships, in one run.

    python bench/bench_binocular.py [--repeats 3] [--out bench/results/binocular.json]

Pairs: Middlebury 2014 Motorcycle as scikit-image ships it (741 x 500 grey, a quarter of the
original; disparities 7..60 px) and the same pair down-sampled twice more (370 x 250), plus the
generated textured pair of the tests (test/stereo_pairs.py: a slanted plane and a box, known
sub-pixel disparity). One disparity range for every method: 0..63 (0..31 at 370 x 250).

Methods (grey views, as the IR cameras give):

* ``ours``: ``BinocularDepth``'s default method, ``sgbm_disparity`` (block 5, the other
  settings MatcherConfig's defaults: uniqueness 5, left-right check 1 px, speckle 100 px / 1 px,
  sub-pixel refinement);
* ``ours_block11``: the same with block 11 (the nodes' and ``stereofas depth``'s default);
* ``ours_speckle``: the previous binocular path, the speckle matcher with the right view as
  reference (``binocular_method='speckle'``, block 11);
* ``sgbm_common``: ``cv2.StereoSGBM_create`` 3-way, blockSize 5, P1 = 8 * 3 * 5^2,
  P2 = 32 * 3 * 5^2, uniquenessRatio 10, speckle window 100 / range 2, the rest OpenCV's
  defaults;
* ``sgbm_common_rgb``: the same on the colour views (Motorcycle only), for reference.

Scores: density = valid estimates / pixels with ground truth; bad > 1 px and bad > 2 px = of
the valid estimates with ground truth, the fraction off by more than 1 / 2 px (so a method does
not lower its bad rate by guessing fewer pixels wrong); wall time per pair (median of the
repeats, OpenCV's default threads).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'test'))

from stereo_pairs import common_sgbm, motorcycle, scores, textured_pair  # noqa: E402

from stereofas_ros.depth import BinocularDepth, MatcherConfig  # noqa: E402


def _pairs() -> list[tuple[str, bool, tuple[np.ndarray, np.ndarray, np.ndarray], int]]:
    """(name, real, (left, right, truth), num_disparities)."""
    return [('Motorcycle 741x500', True, motorcycle(1), 64),
            ('Motorcycle 370x250', True, motorcycle(2), 32),
            ('generated 320x240', False, textured_pair(0), 64)]


def _colour_motorcycle() -> tuple[np.ndarray, np.ndarray]:
    from skimage import data

    left, right, _ = data.stereo_motorcycle()
    return left, right


Method = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _ours(config: MatcherConfig) -> Method:
    return lambda left, right: BinocularDepth(1.0, 1.0, config=config).disparity(left,
                                                                                 right)[0]


def _sgbm(num_disparities: int) -> Method:
    return lambda left, right: common_sgbm(left, right, num_disparities)


def _timed(fn: Method, left: np.ndarray, right: np.ndarray, repeats: int
           ) -> tuple[np.ndarray, float]:
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn(left, right)
        times.append(time.perf_counter() - t)
    assert out is not None
    return out, 1000.0 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeats', type=int, default=3, help='timed runs per method and pair')
    ap.add_argument('--out', default=str(ROOT / 'bench' / 'results' / 'binocular.json'))
    args = ap.parse_args(argv)
    results: dict = {'python': platform.python_version(), 'numpy': np.__version__,
                     'opencv': cv2.__version__, 'cpus': os.cpu_count(),
                     'load_average_start': os.getloadavg(), 'pairs': {}}
    print(f'{"pair":20} {"method":16} {"density":>8} {"bad>1px":>8} {"bad>2px":>8}'
          f' {"ms":>7}')
    for name, real, (left, right, truth), num in _pairs():
        cfg = MatcherConfig(block_size=5, min_disparity=0, num_disparities=num)
        methods = {'ours': (_ours(cfg), left, right),
                   'ours_block11': (_ours(replace(cfg, block_size=11)), left, right),
                   'ours_speckle': (_ours(replace(cfg, block_size=11,
                                                  binocular_method='speckle')), left, right),
                   'sgbm_common': (_sgbm(num), left, right)}
        if name == 'Motorcycle 741x500':
            methods['sgbm_common_rgb'] = (_sgbm(num), *_colour_motorcycle())
        rows = {}
        for method, (fn, lv, rv) in methods.items():
            disp, ms = _timed(fn, lv, rv, args.repeats)
            s = scores(disp, truth)
            rows[method] = {**asdict(s), 'ms': ms}
            print(f'{name:20} {method:16} {100 * s.density:7.1f}% {100 * s.bad1:7.2f}%'
                  f' {100 * s.bad2:7.2f}% {ms:7.1f}', flush=True)
        results['pairs'][name] = {'real': real, 'num_disparities': num, 'methods': rows}
    results['load_average_end'] = os.getloadavg()
    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, indent=2) + '\n', encoding='utf-8')
    print(f'wrote {out_path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
