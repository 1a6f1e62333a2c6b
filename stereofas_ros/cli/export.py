"""``stereofas export BAG OUT_DIR``: a data-set folder (per-frame PNGs, index.csv, session
metadata and calibration) from a recorded session."""

from __future__ import annotations

from stereofas_ros.cli.process import ProgressBar, add_common, print_notes
from stereofas_ros.offline import export_bag


def add_parser(sub) -> None:
    p = sub.add_parser(
        'export', help='write a data-set folder (rgb/, ir/, depth/, rgbi/ PNGs, index.csv)',
        description='Writes one PNG per frame into OUT_DIR/rgb/ (8-bit RGB), ir/ (the 960 nm'
        ' IR registered to the RGB camera, 8 or 16 bit as recorded), depth/ (16-bit'
        ' millimetres registered to the RGB camera, i.e. the aligned depth; 0 = invalid) and'
        ' rgbi/ (4 channels: R, G, B and IR960 in alpha), named <frame index>_<stamp ns>.png;'
        ' index.csv (frame, stamp_ns, subject_id, attack_type, pai_id, the paths, and whether'
        ' the aligned images were recorded or computed); session.yaml and calibration/. The'
        " bag's aligned topics are used where recorded, otherwise computed (depth from the"
        ' speckle images where the bag has no depth). Folders are 0700 and files 0600:'
        ' biometric data.')
    p.add_argument('bag', metavar='BAG', help='recorded bag (rosbag2 folder or .mcap)')
    p.add_argument('out_dir', metavar='OUT_DIR', help='output folder (new or empty)')
    p.add_argument('--force', action='store_true',
                   help='write into a non-empty OUT_DIR, replacing files of the same names')
    p.add_argument('--recompute', action='store_true',
                   help='compute depth and alignment even where the bag has them')
    p.add_argument('--raw', action='store_true', help='also ir_raw/, speckle_raw/ and'
                   ' depth_raw/: the images in the IR camera frame, before alignment')
    add_common(p)
    p.set_defaults(func=run)


def run(args) -> int:
    bar = ProgressBar('export', enabled=not args.no_progress)
    try:
        report = export_bag(args.bag, args.out_dir, force=args.force,
                            calibration_dir=args.calibration, params_file=args.params,
                            recompute=args.recompute,
                            raw=args.raw, jobs=args.jobs, namespace=args.namespace,
                            progress=bar)
    finally:
        bar.close()
    print_notes('export', report)
    print(f'exported {report.frames} frames ({report.aligned_frames} with aligned depth) into'
          f' {args.out_dir} in {report.wall_s:.2f} s')
    print(f'stage parameters: {report.params}')
    for path in report.outputs:
        print(f'wrote: {path}')
    return 0
