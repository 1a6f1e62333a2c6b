"""Speckle-depth benchmark: our matcher against cv2.StereoBM, same frames, same run.

    python bench/bench_depth.py [--repeats 3] [--cv-threads default,1]
                                [--resolutions 640x400,1280x800] [--out bench/results/depth.json]

For each resolution (640x400, the paper's IR stream, and 1280x800, the sensor's full
resolution via ``rig.at_resolution``) the synthetic camera renders the same 30 frames (every
material at 0.3, 0.5 and 1.0 m, two frames each, the Orbbec Astra pattern) once. Then, repeat
after repeat, frame by frame and interleaved (so that every method sees the same machine
load), each method computes the frame; per method the table shows the median wall time per
frame, the mean CPU time per frame (``time.process_time``: all threads of the process), the
ratios ours / StereoBM of both, and the accuracy of each method on the face region (the
presentation mask eroded by one block): % of pixels valid and within 1 % of the true depth,
and the disparity RMSE over its valid face pixels.

The timing runs once per OpenCV thread setting in ``--cv-threads`` ('default' is OpenCV's
own choice, one thread per CPU; '1' is ``cv2.setNumThreads(1)``, for both methods alike):
StereoBM is one large parallel call and scales with OpenCV's threads, our matcher is many
short calls, which OpenCV's thread pool speeds up little but charges CPU time for.

What "StereoBM with default settings" means here (OpenCV 5.1):

* ``stereobm_default``: ``cv2.StereoBM_create()`` exactly as created: numDisparities=64,
  blockSize=21, minDisparity=0, XSOBEL prefilter (size 9, cap 31), textureThreshold=10,
  uniquenessRatio=15, no speckle filter, no left-right check. Its range 0..63 px cannot see
  surfaces farther than z0 (d < 0), so its accuracy there is poor; it is the time reference
  for ``ratio``.
* ``stereobm_range``: the same defaults, with only the search range set to ours
  (minDisparity=-32, numDisparities=96 at 640x400; -64 and 192 at 1280x800), i.e. what is
  needed for StereoBM to cover the scene: ``ratio_range`` is against it.

Inputs to StereoBM: the 8-bit speckle frame (left) and the 16-bit reference scaled to 8 bit
(right); its 16x fixed-point output is converted to pixels (timed) and depth with the same
formula as ours (for the accuracy). Ours is timed up to its 16-bit depth image, what the
speckle_depth node publishes. Single process; ``ours`` uses one band, ``ours_2threads`` two
bands in two threads (``MatcherConfig.threads=2``).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stereofas_ros.camera import Rig, default_rig_dir, load_rig
from stereofas_ros.depth import MatcherConfig, SpeckleDepth, depth_from_disparity
from stereofas_ros.sources import Material, SyntheticCamera, SyntheticConfig, SyntheticFrame

DISTANCES = (0.3, 0.5, 1.0)
FRAME_INDICES = (0, 15)


def render(rig: Rig) -> tuple[list[SyntheticFrame], np.ndarray]:
    frames = []
    ref = None
    for material in Material:
        for z in DISTANCES:
            cam = SyntheticCamera(rig, SyntheticConfig(material=material, distance_m=z))
            ref = cam.reference_image() if ref is None else ref
            frames.extend(cam.render(i) for i in FRAME_INDICES)
    return frames, ref


def stereobm(num: int, minimum: int | None):
    bm = cv2.StereoBM_create()
    if minimum is not None:
        bm.setNumDisparities(num)
        bm.setMinDisparity(minimum)
    lo = bm.getMinDisparity()

    def run(speckle: np.ndarray, ref8: np.ndarray) -> np.ndarray:
        d16 = bm.compute(speckle, ref8)
        return np.where(d16 >= lo * 16, d16.astype(np.float32) / 16.0, np.nan)

    return run, {'numDisparities': bm.getNumDisparities(), 'blockSize': bm.getBlockSize(),
                 'minDisparity': bm.getMinDisparity(), 'preFilterType': bm.getPreFilterType(),
                 'textureThreshold': bm.getTextureThreshold(),
                 'uniquenessRatio': bm.getUniquenessRatio(),
                 'speckleWindowSize': bm.getSpeckleWindowSize(),
                 'disp12MaxDiff': bm.getDisp12MaxDiff()}


def accuracy(frames: list[SyntheticFrame], disps: list[np.ndarray], fx: float, b: float,
             z0: float, erode: int, min_m: float, max_m: float) -> dict:
    n_face = n_ok = n_valid = 0
    sq = []
    kernel = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
    for f, d in zip(frames, disps, strict=True):
        mask = cv2.erode(f.face_mask.astype(np.uint8), kernel).astype(bool)
        z = depth_from_disparity(d, fx, b, z0)
        z = np.where((z >= min_m) & (z <= max_m), np.rint(z * 1000.0) / 1000.0, 0.0)
        valid = z > 0
        ok = valid & (np.abs(z - f.depth_ir) <= 0.01 * f.depth_ir)
        n_face += int(mask.sum())
        n_ok += int(ok[mask].sum())
        n_valid += int(valid[mask].sum())
        sq.append(((d - f.disparity)[mask & valid].astype(np.float64)) ** 2)
    sq_all = np.concatenate(sq)
    return {'within_1pct': n_ok / n_face, 'valid': n_valid / n_face,
            'rmse_px': float(np.sqrt(sq_all.mean())) if sq_all.size else None,
            'face_pixels': n_face}


def time_methods(methods: dict, frames: list[SyntheticFrame], repeats: int,
                 cv_threads: str) -> dict:
    """Interleaved timing of every method on every frame under one OpenCV thread setting:
    per method the median wall time and mean CPU time (ms) per frame."""
    before = cv2.getNumThreads()
    if cv_threads != 'default':
        cv2.setNumThreads(int(cv_threads))
    try:
        for f in frames[:4]:  # warm-up under this setting
            for fn in methods.values():
                fn(f)
        wall: dict[str, list[float]] = {k: [] for k in methods}
        cpu: dict[str, list[float]] = {k: [] for k in methods}
        gc.disable()
        try:
            for _ in range(repeats):
                for f in frames:
                    for k, fn in methods.items():
                        c, t = time.process_time(), time.perf_counter()
                        fn(f)
                        wall[k].append(time.perf_counter() - t)
                        cpu[k].append(time.process_time() - c)
        finally:
            gc.enable()
        threads = cv2.getNumThreads()
    finally:
        cv2.setNumThreads(before)
    out = {'cv_threads': cv_threads, 'cv2_num_threads': threads, 'methods': {}}
    for k in methods:
        out['methods'][k] = {'median_ms': statistics.median(wall[k]) * 1e3,
                             'mean_ms': statistics.fmean(wall[k]) * 1e3,
                             'cpu_ms': statistics.fmean(cpu[k]) * 1e3}
    m = out['methods']
    for k in ('ours', 'ours_2threads'):
        m[k]['ratio'] = m[k]['median_ms'] / m['stereobm_default']['median_ms']
        m[k]['ratio_cpu'] = m[k]['cpu_ms'] / m['stereobm_default']['cpu_ms']
        m[k]['ratio_range'] = m[k]['median_ms'] / m['stereobm_range']['median_ms']
        m[k]['ratio_range_cpu'] = m[k]['cpu_ms'] / m['stereobm_range']['cpu_ms']
    return out


def run_resolution(rig: Rig, config: MatcherConfig, repeats: int,
                   cv_threads: list[str]) -> dict:
    t0 = time.perf_counter()
    frames, ref = render(rig)
    render_s = time.perf_counter() - t0
    fx = rig.ir.intrinsics.fx
    ref8 = np.clip(np.rint(ref / 128.0), 0, 255).astype(np.uint8)  # DN x 128 -> DN
    ours = SpeckleDepth(rig.ir, rig.projector, ref, config)
    ours2 = SpeckleDepth(rig.ir, rig.projector, ref, MatcherConfig(
        **{**config.__dict__, 'threads': 2}))
    bm_default, bm_default_params = stereobm(0, None)
    bm_range, bm_range_params = stereobm(config.num_disparities, config.min_disparity)
    # Timed: what each method delivers, our depth image (the node's output) and StereoBM's
    # disparity; the accuracy is taken from the disparities of both.
    methods = {
        'ours': lambda f: ours.compute(f.speckle).depth_mm,
        'ours_2threads': lambda f: ours2.compute(f.speckle).depth_mm,
        'stereobm_default': lambda f: bm_default(f.speckle, ref8),
        'stereobm_range': lambda f: bm_range(f.speckle, ref8),
    }
    disparity = {
        'ours': lambda f: ours.compute(f.speckle).disparity,
        'ours_2threads': lambda f: ours2.compute(f.speckle).disparity,
        'stereobm_default': methods['stereobm_default'],
        'stereobm_range': methods['stereobm_range'],
    }
    outputs = {k: [fn(f) for f in frames] for k, fn in disparity.items()}  # also warms up
    timings = {n: time_methods(methods, frames, repeats, n) for n in cv_threads}
    erode = config.block_size
    res = {'width': rig.ir.width, 'height': rig.ir.height, 'frames': len(frames),
           'timed_runs_per_method': len(frames) * repeats, 'render_s': render_s,
           'config': config.__dict__, 'stereobm_default_params': bm_default_params,
           'stereobm_range_params': bm_range_params, 'face_erosion_px': erode,
           'methods': {}, 'timings': timings}
    first = timings[cv_threads[0]]['methods']
    for k in methods:
        res['methods'][k] = {
            **first[k],  # the first thread setting's timing, as before
            **accuracy(frames, outputs[k], fx, rig.projector.baseline_m, rig.projector.z0_m,
                       erode, config.min_depth_m, config.max_depth_m),
        }
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeats', type=int, default=3, help='timed passes over the frames')
    ap.add_argument('--cv-threads', default='default,1',
                    help="comma-separated OpenCV thread settings to time under ('default' or"
                         " a number)")
    ap.add_argument('--resolutions', default='640x400,1280x800',
                    help='comma-separated subset of 640x400,1280x800')
    ap.add_argument('--out', default=str(Path(__file__).resolve().parent / 'results'
                                          / 'depth.json'))
    args = ap.parse_args(argv)
    cv_threads = [t.strip() for t in args.cv_threads.split(',') if t.strip()]
    for t in cv_threads:
        if t != 'default' and not t.isdigit():
            ap.error(f"expected --cv-threads of 'default' or numbers, got {t!r}")
    rig = load_rig(default_rig_dir())
    cases = [
        ('640x400', rig, MatcherConfig()),
        ('1280x800', rig.at_resolution((1280, 800), (1280, 960)),
         MatcherConfig(min_disparity=-64, num_disparities=192)),
    ]
    wanted = {r.strip() for r in args.resolutions.split(',') if r.strip()}
    if not wanted <= {c[0] for c in cases}:
        ap.error(f'expected --resolutions from 640x400,1280x800, got {args.resolutions!r}')
    cases = [c for c in cases if c[0] in wanted]
    results = {'python': platform.python_version(), 'numpy': np.__version__,
               'opencv': cv2.__version__, 'cpus': os.cpu_count(),
               'cv2_threads': cv2.getNumThreads(), 'machine': platform.machine(),
               'load_average_start': os.getloadavg(), 'resolutions': {}}
    print(f'{"resolution":10} {"cv thr":>6} {"method":17} {"wall ms":>8} {"cpu ms":>8}'
          f' {"ratio":>6} {"r cpu":>6} {"r_rng":>6} {"within1%":>9} {"valid":>7}'
          f' {"rmse px":>8}')
    for name, r, cfg in cases:
        out = run_resolution(r, cfg, args.repeats, cv_threads)
        results['resolutions'][name] = out
        for setting, timing in out['timings'].items():
            for k, v in timing['methods'].items():
                acc = out['methods'][k]
                ratio = f'{v["ratio"]:.2f}' if 'ratio' in v else '-'
                ratio_c = f'{v["ratio_cpu"]:.2f}' if 'ratio_cpu' in v else '-'
                ratio_r = f'{v["ratio_range"]:.2f}' if 'ratio_range' in v else '-'
                rmse = f'{acc["rmse_px"]:.3f}' if acc['rmse_px'] is not None else '-'
                print(f'{name:10} {setting:>6} {k:17} {v["median_ms"]:8.2f} {v["cpu_ms"]:8.2f}'
                      f' {ratio:>6} {ratio_c:>6} {ratio_r:>6}'
                      f' {100 * acc["within_1pct"]:8.2f}% {100 * acc["valid"]:6.2f}%'
                      f' {rmse:>8}', flush=True)
    results['load_average_end'] = os.getloadavg()
    print(f'load average (1, 5, 15 min) at start {results["load_average_start"]},'
          f' at end {results["load_average_end"]} on {os.cpu_count()} CPUs')
    out_path = Path(args.out)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(results, indent=2) + '\n', encoding='utf-8')
    print(f'wrote {out_path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
