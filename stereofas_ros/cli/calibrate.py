"""``stereofas calibrate``: calibrate one camera, or a pair and their extrinsics, from images
of a calibration board.

    stereofas calibrate --images 'ir/*.png' --second-images 'rgb/*.png' --board circles \\
        --cols 9 --rows 6 --spacing 0.03 --out-dir calib [--names ir,rgb] [--min-views 10]

Writes ``DIR/<name>.yaml`` per camera (ROS camera_info YAML), ``DIR/extrinsics.yaml``
(T_second_from_first: X_second = R X_first + t, metres) with two image sets,
``DIR/summary.yaml`` and ``DIR/report.png``. Every image is first searched for the board:
images without one (or unreadable) are skipped and named in the output and in summary.yaml;
the images with a board must all have one size (else the files of each size are named).
Pairs are matched by sorted file name; a pair counts for the extrinsics only if the board
was found in both images. The distortion model is chosen by the held-out error unless
``--model`` forces one. A calibration that
fails its quality gates, or is worse than the one already in DIR, is refused (exit code 2,
nothing written) unless ``--force``; every file replaced is kept as ``<file>.bak``.
"""

from __future__ import annotations

import glob
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from stereofas_ros.calibration import (
    WORSE_RATIO,
    BoardKind,
    CalibrationResults,
    Detection,
    LensModel,
    QualityGates,
    calibrate_views,
    make_board,
    write_calibration,
)
from stereofas_ros.errors import CalibrationError, ImageFormatError


def add_parser(sub) -> None:
    p = sub.add_parser(
        'calibrate', help='calibrate a camera (or a pair and their extrinsics) from board images',
        description=__doc__.split('\n\n')[0])
    p.add_argument('--images', required=True,
                   help="glob of the first camera's images, quoted (e.g. 'ir/*.png')")
    p.add_argument('--second-images', default=None,
                   help="glob of the second camera's images (same poses, same sorted order)")
    p.add_argument('--board', required=True, choices=[k.value for k in BoardKind],
                   help="circles (symmetric circle or ring grid, the paper's ring board),"
                   ' acircles (asymmetric circle grid), chessboard, charuco')
    p.add_argument('--cols', type=int, required=True,
                   help="OpenCV's pattern size: circles per row, inner corners per row;"
                   ' ChArUco: squares per row')
    p.add_argument('--rows', type=int, required=True,
                   help='circles per column, inner corners per column; ChArUco: squares per'
                   ' column')
    p.add_argument('--spacing', type=float, required=True,
                   help='metres: circle pitch (acircles: row pitch, half the distance of two'
                   ' circles in a row), square size')
    p.add_argument('--out-dir', required=True, help='folder for the calibration files')
    p.add_argument('--names', default='ir,rgb',
                   help='camera names, first,second (default ir,rgb: extrinsics T_rgb_from_ir)')
    p.add_argument('--min-views', type=int, default=QualityGates.min_views,
                   help='views needed (after outlier rejection) to pass the gates')
    p.add_argument('--min-coverage', type=float, default=QualityGates.min_coverage,
                   help='fraction of the image grid cells that must hold detected points')
    p.add_argument('--max-rms', type=float, default=QualityGates.max_rms,
                   help='largest acceptable RMS reprojection error, px')
    p.add_argument('--ring', action='store_true',
                   help="circles: the circles are rings (the paper's ring board)")
    p.add_argument('--radius', type=float, default=None,
                   help='circle (ring outer) radius, metres (default 0.3 x the circle'
                   ' distance); used to remove the perspective bias of circle centres')
    p.add_argument('--inner-radius', type=float, default=None,
                   help='ring inner radius, metres (implies --ring; default 0.55 x radius)')
    p.add_argument('--marker-size', type=float, default=None,
                   help='ChArUco marker side, metres (default 0.7 x spacing)')
    p.add_argument('--dictionary', default='4X4_50',
                   help="ChArUco ArUco dictionary, OpenCV's name without DICT_ (4X4_50)")
    p.add_argument('--refine-stereo', action='store_true',
                   help='refine intrinsics and extrinsics jointly after the fixed-intrinsics'
                   ' stereo step')
    p.add_argument('--model', default='auto', choices=['auto', *[m.value for m in LensModel]],
                   help='distortion model: auto (default: k1,k2, then p1,p2 and k3 only when'
                   ' the leave-one-view-out error drops and the views determine them),'
                   ' k1k2, k1k2p (+ tangential), full (+ k3), rational (+ k4..k6)')
    p.add_argument('--force', action='store_true',
                   help='write even if the gates fail or the result is worse than the'
                   f' existing one (RMS > {WORSE_RATIO:g} x); the old files stay as .bak')
    p.set_defaults(func=run)


def find_images(pattern: str, option: str) -> list[Path]:
    """Sorted files matching a glob (``~`` and ``**`` work)."""
    paths = sorted(Path(p) for p in glob.glob(os.path.expanduser(pattern), recursive=True)
                   if os.path.isfile(p))
    if not paths:
        raise CalibrationError(f'expected images matching {option} {pattern!r}, got none')
    return paths


def load_image(path: Path) -> np.ndarray:
    """An image as grey (H, W) uint8 / uint16 or RGB (H, W, 3) uint8 / uint16."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ImageFormatError(f'expected a readable image at {path}, got none')
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def detect_all(board, paths: list[Path], name: str) -> list[Detection]:
    """The board searched in every image; an image that cannot be read, or holds no board,
    is a not-found detection with its reason (skipped by the calibration)."""
    dets = []
    for p in paths:
        try:
            dets.append(board.detect(load_image(p)))
        except ImageFormatError as exc:
            dets.append(Detection.failed(f'not an image: {exc}'))
    found = sum(d.ok for d in dets)
    print(f'{name}: board found in {found} of {len(paths)} images')
    for p, d in zip(paths, dets, strict=True):
        if not d.ok:
            print(f'  skipped {p.name}: {d.reason}')
    return dets


def _parse_names(text: str, two: bool) -> tuple[str, str]:
    names = [n.strip() for n in text.split(',')]
    if len(names) == 1 and not two:
        names.append('second')
    if len(names) != 2 or not all(names) or names[0] == names[1]:
        raise CalibrationError(f'expected --names first,second (two different names), got'
                               f' {text!r}')
    for n in names:
        if os.sep in n or n.startswith('.'):
            raise CalibrationError(f'expected a plain camera name, got {n!r}')
    return names[0], names[1]


def print_results(results: CalibrationResults, files: dict[str, list[Path]]) -> None:
    for name, m in results.mono.items():
        c = m.camera
        i = c.intrinsics
        print(f'{name}: RMS {m.rms:.4f} px over {m.views} views, coverage {m.coverage:.0%},'
              f' fx {i.fx:.3f} fy {i.fy:.3f} cx {i.cx:.3f} cy {i.cy:.3f},'
              f' D {[round(x, 6) for x in c.distortion.coeffs]}')
        print(f'  model {m.model.reason}')
        print('  std ' + ', '.join(f'{k} {v:.3g}' for k, v in m.std.items()))
        for w in m.warnings:
            print(f'  warning: {w}')
        if m.skipped:
            print(f'  skipped (no board): {", ".join(m.skipped)}')
        for k in m.rejected:
            print(f'  rejected outlier view {files[name][k].name}:'
                  f' {m.per_view_errors[k]:.3f} px')
        for r in m.reasons:
            print(f'  gate failed: {r}')
    s = results.stereo
    if s is not None:
        t = s.T_second_from_first
        tm = t.t * 1000.0
        print(f'stereo T_{s.second.name}_from_{s.first.name}: RMS {s.rms:.4f} px over'
              f' {len(s.pairs)} pairs, t = ({tm[0]:.3f}, {tm[1]:.3f}, {tm[2]:.3f}) mm,'
              f' rotation {t.rotation_angle_deg():.4f} deg')
        for r in s.reasons:
            print(f'  gate failed: {r}')


def run(args) -> int:
    two = args.second_images is not None
    first_name, second_name = _parse_names(args.names, two)
    board = make_board(args.board, args.cols, args.rows, args.spacing,
                       marker_m=args.marker_size, dictionary=args.dictionary, ring=args.ring,
                       radius_m=args.radius, inner_radius_m=args.inner_radius)
    gates = QualityGates(min_views=args.min_views, min_coverage=args.min_coverage,
                         max_rms=args.max_rms)
    first_paths = find_images(args.images, '--images')
    files = {first_name: first_paths}
    second = None
    if two:
        second_paths = find_images(args.second_images, '--second-images')
        if len(second_paths) != len(first_paths):
            raise CalibrationError(
                f'expected as many --second-images as --images (pairs by sorted order), got'
                f' {len(second_paths)} and {len(first_paths)}')
        files[second_name] = second_paths
    first = detect_all(board, first_paths, first_name)
    if two:
        second = detect_all(board, files[second_name], second_name)
    results = calibrate_views(first, second, names=(first_name, second_name), gates=gates,
                              refine_stereo=args.refine_stereo, model=args.model,
                              labels=[[p.name for p in files[n]] for n in files])
    print_results(results, files)
    written = write_calibration(args.out_dir, results, force=args.force)
    if not results.passed_gates:
        print('warning: the gates failed; written anyway (--force)', file=sys.stderr)
    for key, path in written.items():
        print(f'wrote {key}: {path}')
    return 0
