"""D2C benchmark: our aligner against cv2.registerDepth, same frames, same run.

    python bench/bench_d2c.py [--frames 8] [--repeats 15] [--out bench/results/d2c.json]

For each resolution (640x400 -> 640x480, the paper's streams, and 1280x800 -> 1280x960, the
sensors' full resolution) synthetic depth frames of a live face are rendered once; then every
repeat times, frame by frame and interleaved, our ``DepthToColor.align`` (footprint fill on,
the default, and off) and ``cv2.registerDepth`` (depthDilation False and True). The table
reports the median time per frame and ratio = ours / cv2 (no dilation); the target is
<= 0.7 at 640x400. A D435-like rig (colour f = 613 px at 1280x720 over depth f = 390 px at
640x480), where the footprint pass fills most of the image, is timed for information.

Note: cv2.registerDepth does not undistort the depth image; it is given the same depth and
K, so its timing is what matters here (the IR model's distortion costs us nothing per frame:
the undistorted rays are precomputed). Ours also produces the source-index map that the IR /
RGBI registration reuses; cv2 gives depth only.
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

from stereofas_ros.align import D2COptions, DepthToColor, make_rgbi, pack_point_cloud
from stereofas_ros.camera import CameraModel, Extrinsics, Intrinsics, default_rig_dir, load_rig
from stereofas_ros.sources import SyntheticCamera, SyntheticConfig


def _cv2(ir: CameraModel, rgb: CameraModel, ext: Extrinsics, dilation: bool):
    args = (ir.K, rgb.K, rgb.distortion.array, ext.matrix)
    size = (rgb.width, rgb.height)
    return lambda d: cv2.registerDepth(*args, d, size, depthDilation=dilation)


Frame = tuple[np.ndarray, np.ndarray, np.ndarray]  # depth (uint16 mm), IR (uint8), RGB


def run_case(name: str, ir: CameraModel, rgb: CameraModel, ext: Extrinsics,
             frames: list[Frame], repeats: int) -> dict:
    t0 = time.perf_counter()
    ours = DepthToColor(ir, rgb, ext)
    build_s = time.perf_counter() - t0
    direct = DepthToColor(ir, rgb, ext, D2COptions(fill_upsampling_holes=False))
    reg_cv2 = _cv2(ir, rgb, ext, False)
    reg_cv2_dil = _cv2(ir, rgb, ext, True)

    def pipeline(f: Frame) -> None:
        """What the node does per frame: depth, IR, RGBI, cloud (packed for PointCloud2)."""
        a = ours.align(f[0])
        ir_a = a.image(f[1])
        make_rgbi(f[2], ir_a)
        pack_point_cloud(ours.point_cloud(a), f[2], ir_a).tobytes()

    methods = {
        'ours': lambda f: ours.align(f[0]),
        'ours_direct_only': lambda f: direct.align(f[0]),
        'cv2': lambda f: reg_cv2(f[0]),
        'cv2_dilation': lambda f: reg_cv2_dil(f[0]),
        'ours_full_pipeline': pipeline,
    }
    times: dict[str, list[float]] = {k: [] for k in methods}
    for fn in methods.values():  # warm up (caches, allocator)
        fn(frames[0])
    gc.disable()
    try:
        for _ in range(repeats):
            for f in frames:
                for k, fn in methods.items():
                    t = time.perf_counter_ns()
                    fn(f)
                    times[k].append((time.perf_counter_ns() - t) / 1e6)
    finally:
        gc.enable()
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        'case': name,
        'ir': [ir.width, ir.height],
        'rgb': [rgb.width, rgb.height],
        'frames': len(frames),
        'repeats': repeats,
        'build_s': round(build_s, 3),
        'footprint_fraction': ours.footprint_fraction,
        'median_ms': {k: round(v, 3) for k, v in med.items()},
        'p90_ms': {k: round(float(np.percentile(v, 90)), 3) for k, v in times.items()},
        'ratio': round(med['ours'] / med['cv2'], 3),
        'ratio_direct_only': round(med['ours_direct_only'] / med['cv2'], 3),
        'ratio_vs_cv2_dilation': round(med['ours'] / med['cv2_dilation'], 3),
    }


def synthetic_frames(rig, n: int) -> list[Frame]:
    cam = SyntheticCamera(rig, SyntheticConfig(distance_m=0.5))
    frames = [cam.render(i * 7) for i in range(n)]
    return [(f.depth_ir_mm, f.ir, f.rgb) for f in frames]


def d435_frames(ir: CameraModel, rgb: CameraModel, n: int) -> list[Frame]:
    """Slanted walls (depth), with noise images standing in for IR and RGB."""
    rays = ir.pixel_rays()
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        th = np.radians(-20.0 + 5.0 * i)
        z = (700.0 + 20.0 * i) / (np.sin(th) * rays[..., 0] + np.cos(th))
        out.append((np.rint(z).astype(np.uint16),
                    rng.integers(0, 256, (ir.height, ir.width), dtype=np.uint8),
                    rng.integers(0, 256, (rgb.height, rgb.width, 3), dtype=np.uint8)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--frames', type=int, default=8)
    ap.add_argument('--repeats', type=int, default=15)
    ap.add_argument('--out', default=str(Path(__file__).resolve().parent / 'results' /
                                         'd2c.json'))
    ap.add_argument('--no-d435', action='store_true', help='skip the D435-like case')
    args = ap.parse_args(argv)
    rig = load_rig(default_rig_dir())
    results = []
    for name, r in (('640x400->640x480', rig),
                    ('1280x800->1280x960', rig.at_resolution((1280, 800), (1280, 960)))):
        frames = synthetic_frames(r, args.frames)
        results.append(run_case(name, r.ir, r.rgb, r.T_rgb_from_ir, frames, args.repeats))
    if not args.no_d435:
        ir = CameraModel(Intrinsics(390.0, 390.0, 319.5, 239.5, 640, 480), name='depth')
        rgb = CameraModel(Intrinsics(613.0, 613.0, 639.5, 359.5, 1280, 720), name='color')
        ext = Extrinsics.create(np.eye(3), [0.015, 0.0, 0.0])
        results.append(run_case('d435-like 640x480->1280x720', ir, rgb, ext,
                                d435_frames(ir, rgb, args.frames), args.repeats))

    head = (f'{"case":30s} {"ours":>8s} {"direct":>8s} {"cv2":>8s} {"cv2 dil":>8s}'
            f' {"ratio":>6s} {"ratio*":>6s} {"pipeline":>9s}')
    print(head)
    print('-' * len(head))
    for r in results:
        m = r['median_ms']
        print(f'{r["case"]:30s} {m["ours"]:8.2f} {m["ours_direct_only"]:8.2f} {m["cv2"]:8.2f}'
              f' {m["cv2_dilation"]:8.2f} {r["ratio"]:6.2f} {r["ratio_direct_only"]:6.2f}'
              f' {m["ours_full_pipeline"]:9.2f}')
    print('median ms per frame; ratio = ours / cv2.registerDepth(depthDilation=False),'
          ' ratio* = ours with footprint fill off; target ratio <= 0.7 at 640x400;'
          ' pipeline = align + IR + RGBI + packed cloud (what the node does per frame)')
    meta = {
        'python': sys.version.split()[0], 'numpy': np.__version__, 'opencv': cv2.__version__,
        'cv2_threads': cv2.getNumThreads(), 'cpus': os.cpu_count(),
        'machine': platform.machine(), 'processor': platform.processor(),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({'meta': meta, 'results': results}, indent=2) + '\n')
    print(f'wrote {out}')
    first = results[0]
    return 0 if first['ratio'] <= 0.7 else 1


if __name__ == '__main__':
    sys.exit(main())
