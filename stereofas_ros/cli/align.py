"""``stereofas align``: depth (and IR, RGB) registered to the RGB camera, from files."""

from __future__ import annotations

from stereofas_ros.align import D2COptions, DepthToColor, make_rgbi
from stereofas_ros.camera import load_camera_model, load_extrinsics
from stereofas_ros.cli._io import add_force, check_outputs, read_image, write_image
from stereofas_ros.errors import StereofasError


def add_parser(sub) -> None:
    p = sub.add_parser('align', help='align a depth PNG (16-bit mm, IR frame) to the RGB camera')
    p.add_argument('--depth', required=True, help='depth PNG, 16-bit millimetres, IR frame')
    p.add_argument('--ir-info', required=True, help='IR camera YAML (camera_calibration format)')
    p.add_argument('--rgb-info', required=True, help='RGB camera YAML')
    p.add_argument('--extrinsics', required=True, help='T_rgb_from_ir YAML')
    p.add_argument('--out', required=True, help='aligned depth PNG (16-bit mm, RGB frame)')
    p.add_argument('--ir', help='IR image (IR frame) to register too')
    p.add_argument('--out-ir', help='registered IR PNG')
    p.add_argument('--rgb', help='RGB image, to build the RGB+IR960 image')
    p.add_argument('--out-rgbi', help='RGBA PNG: R, G, B and IR960 in the alpha channel')
    p.add_argument('--ir-bits', type=int, default=16, help='significant bits of a 16-bit IR')
    p.add_argument('--no-fill', action='store_true', help='leave upsampling holes empty')
    p.add_argument('--hole-fill', type=int, default=0, metavar='PIXELS',
                   help='fill holes of missing depth up to this area (default 0: off)')
    add_force(p)
    p.set_defaults(func=run)


def run(args) -> int:
    if bool(args.ir) != bool(args.out_ir) and not args.out_rgbi:
        raise StereofasError('expected --ir together with --out-ir (or --out-rgbi)')
    if bool(args.rgb) != bool(args.out_rgbi):
        raise StereofasError('expected --rgb together with --out-rgbi')
    if args.out_rgbi and not args.ir:
        raise StereofasError('expected --ir for --out-rgbi (its fourth channel)')
    import numpy as np

    check_outputs((args.out, args.out_ir, args.out_rgbi), args.force)
    ir_model = load_camera_model(args.ir_info)
    rgb_model = load_camera_model(args.rgb_info)
    aligner = DepthToColor(ir_model, rgb_model, load_extrinsics(args.extrinsics),
                           D2COptions(not args.no_fill, args.hole_fill))
    depth = read_image(args.depth, dtype=np.uint16, what='16-bit depth')
    ir = read_image(args.ir, what='IR') if args.ir else None
    rgb = read_image(args.rgb, color=True, what='RGB') if args.out_rgbi else None
    # everything computed before anything is written: a failure leaves no output behind
    al = aligner.align(depth)
    ir_al = al.image(ir) if ir is not None else None
    rgbi = None
    if rgb is not None and ir_al is not None:
        rgbi = make_rgbi(rgb, ir_al, 8 if ir_al.dtype == np.uint8 else args.ir_bits)
    write_image(args.out, al.depth_mm)
    print(f'{args.out}: {int((al.depth_mm > 0).sum())} of {al.depth_mm.size} pixels with depth')
    if args.out_ir and ir_al is not None:
        write_image(args.out_ir, ir_al)
        print(f'{args.out_ir}: registered IR')
    if args.out_rgbi and rgbi is not None:
        write_image(args.out_rgbi, rgbi, rgb=True)
        print(f'{args.out_rgbi}: RGB + IR960 (alpha)')
    return 0
