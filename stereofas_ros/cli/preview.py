"""``stereofas preview BAG OUT.png``: one frame as the paper's Figure 6 (before and after
alignment, and depth edges over the RGB image)."""

from __future__ import annotations

from stereofas_ros.cli._io import add_force
from stereofas_ros.cli.process import add_common, print_notes
from stereofas_ros.offline import preview_bag


def add_parser(sub) -> None:
    p = sub.add_parser(
        'preview', help="one frame like the paper's Figure 6, as a PNG",
        description='Six labelled panels: RGB, IR and depth before alignment (IR camera'
        ' frame); IR and depth after alignment (RGB camera frame); depth edges over the RGB'
        ' image. Depth is colour-mapped (near = red) with a legend of its range in mm.')
    p.add_argument('bag', metavar='BAG', help='recorded bag (rosbag2 folder or .mcap)')
    p.add_argument('out_png', metavar='OUT.png', help='output PNG (new, unless --force)')
    p.add_argument('--frame', type=int, help='frame index (0-based; default: the first frame'
                   ' with everything the preview shows)')
    p.add_argument('--recompute', action='store_true',
                   help='compute depth and alignment even where the bag has them')
    add_common(p, jobs=False)
    add_force(p)
    p.set_defaults(func=run)


def run(args) -> int:
    out, result, report = preview_bag(args.bag, args.out_png, frame=args.frame,
                                      calibration_dir=args.calibration,
                                      params_file=args.params,
                                      recompute=args.recompute, namespace=args.namespace,
                                      force=args.force)
    print_notes('preview', report)
    print(f'frame {result.index} (stamp {result.stamp_ns}; depth {result.depth_source},'
          f' alignment {result.aligned_source}): {out}')
    return 0
