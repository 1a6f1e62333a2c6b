"""``stereofas dataset build|split|report``: many recorded sessions into one FAS data set
(on Dask), its subject-disjoint protocols, its report."""

from __future__ import annotations

import sys

from stereofas_ros.cli.process import default_jobs
from stereofas_ros.errors import ConfigError


def add_parser(sub) -> None:
    p = sub.add_parser('dataset', help='build a data set from many sessions (Dask), split it,'
                       ' report on it')
    ds = p.add_subparsers(dest='dataset_command', required=True, metavar='{build,split,report}')
    b = ds.add_parser(
        'build', help='every session under SESSIONS_ROOT into the data set OUT',
        description='Finds every session folder (bag/ + session.yaml) under SESSIONS_ROOT and'
        ' exports each as `stereofas export` does (depth and D2C computed with its recorded'
        ' calibration and stage parameters where the bag has no aligned topics) into'
        ' OUT/sessions/<session>/, with a face box, quality figures and face crops'
        ' (crops/rgb, ir, depth) per frame; then OUT/manifest.csv and manifest.parquet (one'
        ' row per frame), OUT/sessions.csv (one row per session: ok or its error),'
        ' OUT/dataset.yaml and OUT/report.html. One Dask task per session: a LocalCluster of'
        ' --workers processes, or the cluster of --scheduler (its workers must see SESSIONS_ROOT'
        ' and OUT at the same paths: a shared filesystem); --workers 1 runs here without Dask.'
        ' A session whose output records the same content hashes (bag, calibration,'
        ' session.yaml, options, package version) is kept as it is. Exit 1 when a session'
        ' failed (the others are built).')
    b.add_argument('sessions_root', metavar='SESSIONS_ROOT', help='folder of session folders')
    b.add_argument('out', metavar='OUT', help='data-set folder (made if missing)')
    b.add_argument('--scheduler', metavar='ADDRESS', help='a running Dask scheduler, e.g.'
                   ' tcp://host:8786 (`dask scheduler`, `dask worker ADDRESS`)')
    b.add_argument('--workers', type=int, default=default_jobs(),
                   help='LocalCluster worker processes (default: the CPUs, at most 8); 1: in'
                   ' this process, without Dask; ignored with --scheduler')
    b.add_argument('--force', action='store_true', help='rebuild every session')
    b.add_argument('--min-quality', metavar='FIGURE=VALUE', action='append', default=[],
                   help='leave frames with FIGURE below VALUE (or no face) out of the'
                   ' manifest; FIGURE: sharpness, rgb_mean, ir_mean, face_distance_m,'
                   ' depth_valid; repeatable')
    b.add_argument('--crop-size', type=int, default=None, help='face crop side in px'
                   ' (default 112)')
    b.add_argument('--detect-every', type=int, default=None, help='run the face detector on'
                   ' every N-th frame, the box kept in between (default 5)')
    b.add_argument('--no-progress', action='store_true', help='no progress bar on stderr')
    b.set_defaults(func=run_build)
    s = ds.add_parser(
        'split', help='subject-disjoint train/dev/test protocols of a built data set',
        description='Writes OUT/protocols/grandtest/{train,dev,test}.csv (manifest rows; no'
        ' subject in two splits; each attack type in every split where the subjects allow;'
        ' deterministic for --seed) and OUT/protocols/loo_<attack>/ for each attack type'
        ' (train and dev without it, test with live and it only), each with protocol.yaml;'
        ' then rewrites OUT/report.html.')
    s.add_argument('out', metavar='OUT', help='a data set built by `stereofas dataset build`')
    s.add_argument('--by', choices=('subject',), default='subject',
                   help='what no two splits share')
    s.add_argument('--ratios', default='0.6,0.2,0.2', help='train,dev,test fractions of the'
                   ' subjects (default 0.6,0.2,0.2)')
    s.add_argument('--seed', type=int, default=0, help='shuffle seed (default 0)')
    s.set_defaults(func=run_split)
    r = ds.add_parser('report', help='rewrite OUT/report.html and its charts')
    r.add_argument('out', metavar='OUT', help='a data set built by `stereofas dataset build`')
    r.set_defaults(func=run_report)


def parse_min_quality(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        key, sep, value = item.partition('=')
        try:
            out[key.strip()] = float(value)
        except ValueError:
            sep = ''
        if not sep:
            raise ConfigError(f'expected --min-quality FIGURE=VALUE, got {item!r}')
    return out


class SessionBar:
    """tqdm over the sessions (on stderr), each finished session's status in the postfix."""

    def __init__(self, total: int, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit='session', disable=not enabled, file=sys.stderr,
                        dynamic_ncols=True)
        self.failed = 0

    def __call__(self, result) -> None:
        self.failed += not result.ok
        self.bar.set_postfix_str(f'{result.session}: {"ok" if result.ok else "error"}'
                                 f'{", reused" if result.reused else ""}; {self.failed} failed')
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def run_build(args) -> int:
    from stereofas_ros.dataset import BuildOptions, build_dataset, find_sessions, write_report

    options = BuildOptions(**{k: v for k, v in (('crop_size', args.crop_size),
                                                ('detect_every', args.detect_every))
                              if v is not None})
    min_quality = parse_min_quality(args.min_quality)
    bar = SessionBar(len(find_sessions(args.sessions_root)), not args.no_progress)
    try:
        summary = build_dataset(args.sessions_root, args.out, scheduler=args.scheduler,
                                workers=args.workers, force=args.force, options=options,
                                min_quality=min_quality, progress=bar)
    finally:
        bar.close()
    report = write_report(args.out)
    where = args.scheduler or ('this process' if args.workers == 1
                               else f'a LocalCluster of {args.workers} workers')
    print(f'{len(summary.results)} session(s) in {args.out} on {where} in'
          f' {summary.wall_s:.1f} s: {summary.built} built, {summary.reused} unchanged'
          f' (kept), {len(summary.failed)} failed; {summary.frames} frames in the manifest'
          + (f', {summary.dropped} left out by --min-quality' if min_quality else ''))
    for r in summary.failed:
        print(f'stereofas dataset: error: {r.session}: {r.status}', file=sys.stderr)
    for path in [*summary.outputs, report]:
        print(f'wrote: {path}')
    return 1 if summary.failed else 0


def run_split(args) -> int:
    from stereofas_ros.dataset import parse_ratios, write_protocols, write_report

    folders = write_protocols(args.out, parse_ratios(args.ratios), args.seed, by=args.by)
    report = write_report(args.out)
    for f in folders:
        print(f'wrote: {f}')
    print(f'wrote: {report}')
    return 0


def run_report(args) -> int:
    from stereofas_ros.dataset import write_report

    print(f'wrote: {write_report(args.out)}')
    return 0
