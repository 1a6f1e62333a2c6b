"""``stereofas depth``: depth from a speckle image (or a rectified IR pair), from files."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from stereofas_ros.camera import Projector, load_camera_model, load_projector
from stereofas_ros.cli._io import add_force, check_outputs, read_image, write_image, write_npy
from stereofas_ros.depth import BinocularDepth, MatcherConfig, SpeckleDepth
from stereofas_ros.errors import StereofasError


def add_parser(sub) -> None:
    p = sub.add_parser('depth', help='depth PNG (16-bit mm) from a speckle image and its'
                       ' reference (monocular) or from a rectified left/right pair')
    mono = p.add_argument_group('monocular')
    mono.add_argument('--speckle', help='speckle image (8 or 16 bit)')
    mono.add_argument('--reference', help='reference speckle image recorded at z0')
    mono.add_argument('--z0', type=float, help='reference plane distance (m)')
    bino = p.add_argument_group('binocular')
    bino.add_argument('--left', help='left rectified IR image')
    bino.add_argument('--right', help='right rectified IR image')
    bino.add_argument('--doffs', type=float, default=0.0, help='cx_right - cx_left (px)')
    p.add_argument('--fx', type=float, help='IR focal length (px)')
    p.add_argument('--baseline', type=float, help='baseline (m; projector side is the sign)')
    p.add_argument('--rig', help='rig folder: fx from ir.yaml, baseline/z0/reference from'
                   ' projector.yaml')
    p.add_argument('--projector', help='projector YAML (baseline, z0, reference)')
    p.add_argument('--out', required=True, help='depth PNG, 16-bit millimetres')
    p.add_argument('--disparity-out', help='float32 disparity (px, NaN = invalid) as .npy')
    d = MatcherConfig()
    p.add_argument('--block-size', type=int, default=d.block_size)
    p.add_argument('--min-disparity', type=int)
    p.add_argument('--num-disparities', type=int)
    p.add_argument('--min-depth', type=float, default=d.min_depth_m, help='m')
    p.add_argument('--max-depth', type=float, default=d.max_depth_m, help='m')
    add_force(p)
    p.set_defaults(func=run)


def _geometry(args) -> tuple[float, Projector]:
    fx = args.fx
    proj: Projector | None = None
    if args.rig:
        rig = Path(args.rig)
        fx = fx or load_camera_model(rig / 'ir.yaml').intrinsics.fx
        proj = load_projector(rig / 'projector.yaml')
    if args.projector:
        proj = load_projector(args.projector)
    proj = proj or Projector(args.baseline or 0.0, args.z0 or 1.0, '')
    if args.baseline:
        proj = replace(proj, baseline_m=args.baseline)
    if args.z0:
        proj = replace(proj, z0_m=args.z0)
    if not fx:
        raise StereofasError('expected --fx or --rig')
    proj.validate()
    return fx, proj


def run(args) -> int:
    mono = bool(args.speckle)
    if mono == bool(args.left or args.right):
        raise StereofasError('expected either --speckle (monocular) or --left and --right'
                             ' (binocular)')
    check_outputs((args.out, args.disparity_out), args.force)
    fx, proj = _geometry(args)
    cfg = MatcherConfig(block_size=args.block_size, min_depth_m=args.min_depth,
                        max_depth_m=args.max_depth)
    if not mono:
        cfg = replace(cfg, min_disparity=0, num_disparities=128)
    if args.min_disparity is not None:
        cfg = replace(cfg, min_disparity=args.min_disparity)
    if args.num_disparities is not None:
        cfg = replace(cfg, num_disparities=args.num_disparities)
    if mono:
        ref_path = args.reference or proj.reference
        if not ref_path:
            raise StereofasError('expected --reference (or a projector YAML naming one)')
        if not (args.z0 or args.projector or args.rig):
            raise StereofasError('expected --z0 (or --projector / --rig)')
        speckle = read_image(args.speckle, what='speckle')
        result = SpeckleDepth(fx, proj, read_image(ref_path, what='reference'), cfg).compute(
            speckle)
    else:
        if not (args.left and args.right):
            raise StereofasError('expected both --left and --right')
        result = BinocularDepth(fx, proj.baseline_m, args.doffs, cfg).compute(
            read_image(args.left, what='left'), read_image(args.right, what='right'))
    write_image(args.out, result.depth_mm)
    if args.disparity_out:
        write_npy(args.disparity_out, result.disparity.astype(np.float32))
    valid = result.depth_mm > 0
    med = float(np.median(result.depth_mm[valid])) if valid.any() else 0.0
    print(f'{args.out}: {valid.mean():.1%} valid, median depth {med:.0f} mm')
    return 0
