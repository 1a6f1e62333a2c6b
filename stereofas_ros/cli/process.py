"""``stereofas process IN_BAG OUT_BAG``: depth and D2C for every frame of a recorded session,
into a new bag, with the session's stored calibration or another one."""

from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path
from typing import TextIO

from stereofas_ros.cli._io import add_force
from stereofas_ros.contract import CALIBRATION_DIR, SESSION_YAML
from stereofas_ros.errors import StereofasError
from stereofas_ros.offline import Report, process_bag
from stereofas_ros.session import session_folder


def default_jobs() -> int:
    return max(1, min(os.cpu_count() or 1, 8))


def add_common(p, *, jobs: bool = True) -> None:
    """Options shared by process, export and preview."""
    p.add_argument('--calibration', metavar='DIR',
                   help='rig folder (ir.yaml, rgb.yaml, extrinsics.yaml, projector.yaml and its'
                   " reference PNG) to compute with; default: the session's stored calibration"
                   ' (its calibration/ folder and the camera_info of each frame)')
    p.add_argument('--params', metavar='FILE',
                   help='stage parameters to compute with: YAML with depth: (the matcher) and'
                   ' align: (D2C, ir_bits) mappings, or a session.yaml; default: the ones the'
                   " session recorded live (session.yaml's pipeline section), else the defaults")
    p.add_argument('--namespace', help='camera namespace of the topics (default: found in the'
                   ' bag, e.g. /camera)')
    if jobs:
        p.add_argument('--jobs', type=int, default=default_jobs(),
                       help='worker processes (default: the number of CPUs, at most 8)')
        p.add_argument('--no-progress', action='store_true', help='no progress bar on stderr')


def add_parser(sub) -> None:
    p = sub.add_parser(
        'process', help='compute depth and D2C for every frame of a bag into a new bag',
        description='Computes depth and the aligned (D2C) images for every frame of IN_BAG,'
        ' exactly as the speckle_depth and d2c_aligner nodes do, and writes a new bag OUT_BAG'
        ' (never overwritten) with the raw topics copied as they are, the computed depth/* and'
        ' aligned/* topics and the session metadata; session.yaml and the calibration used'
        ' (calibration/) go beside OUT_BAG, as in a recorded session: give OUT_BAG as'
        ' NEW_SESSION_FOLDER/bag.')
    p.add_argument('in_bag', metavar='IN_BAG', help='recorded bag (rosbag2 folder or .mcap)')
    p.add_argument('out_bag', metavar='OUT_BAG', help='new bag folder (must not exist, unless'
                   ' --force: the old output, with its session.yaml and calibration/, is'
                   ' replaced once the new one is complete)')
    add_common(p)
    add_force(p)
    p.set_defaults(func=run)


def set_aside(in_bag: Path, out_bag: Path) -> list[tuple[Path, Path]]:
    """``--force``: move an existing output (the bag, and the session.yaml and calibration/
    beside it) to hidden names, to be removed once the new one is complete or put back if it
    fails. Never the input's own bag or session."""
    in_session = session_folder(in_bag)
    inputs = {in_bag.resolve().parent} | ({in_session.resolve()} if in_session else set())
    if in_bag.resolve() == out_bag.resolve() or out_bag.parent.resolve() in inputs:
        raise StereofasError(f'expected an output outside the input session, got {out_bag}'
                             f' for {in_bag} (--force never replaces the input)')
    moved = []
    for p in (out_bag, out_bag.parent / SESSION_YAML, out_bag.parent / CALIBRATION_DIR):
        if p.exists() or p.is_symlink():
            aside = p.with_name(f'.{p.name}.replaced-{os.getpid()}')
            os.rename(p, aside)
            moved.append((p, aside))
    return moved


class ProgressBar:
    """A one-line progress bar on stderr (on a terminal; elsewhere a line every 10 %)."""

    def __init__(self, label: str, stream: TextIO | None = None, enabled: bool = True) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and self.stream.isatty()
        self.t0 = time.perf_counter()
        self._last = 0.0
        self._step = -1
        self._drawn = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        now = time.perf_counter()
        frac = min(done / total, 1.0)
        rate = done / max(now - self.t0, 1e-9)
        eta = (total - done) / rate if rate > 0 else 0.0
        text = (f'{self.label} [{"#" * int(frac * 30):<30}] {done}/{total} frames'
                f' {rate:5.1f} fps, {eta:4.0f} s left')
        if self.tty:
            if now - self._last >= 0.1 or done == total:
                self.stream.write('\r' + text)
                self.stream.flush()
                self._last = now
                self._drawn = True
        elif int(frac * 10) > self._step:
            self._step = int(frac * 10)
            self.stream.write(text + '\n')
            self.stream.flush()

    def close(self) -> None:
        if self._drawn:
            self.stream.write('\n')
            self.stream.flush()


def print_notes(command: str, report: Report) -> None:
    for note in report.notes:
        print(f'stereofas {command}: warning: {note}', file=sys.stderr)
    if report.problem_frames:
        print(f'stereofas {command}: warning: {report.problem_frames} frame(s) incomplete,'
              ' e.g.:', file=sys.stderr)
        for p in report.problems[:5]:
            print(f'  {p}', file=sys.stderr)


def run(args) -> int:
    moved = set_aside(Path(args.in_bag), Path(args.out_bag)) if args.force else []
    bar = ProgressBar('process', enabled=not args.no_progress)
    try:
        report = process_bag(args.in_bag, args.out_bag, calibration_dir=args.calibration,
                             params_file=args.params, jobs=args.jobs,
                             namespace=args.namespace, progress=bar)
    except BaseException:
        for p, aside in reversed(moved):  # the old output back (the new one removed itself)
            os.rename(aside, p)
        raise
    finally:
        bar.close()
    for _, aside in moved:
        if aside.is_dir() and not aside.is_symlink():
            shutil.rmtree(aside)
        else:
            aside.unlink()
    print_notes('process', report)
    print(f'processed {report.frames} frames ({report.duration_s:.2f} s of session) in'
          f' {report.wall_s:.2f} s: {report.realtime_factor:.2f}x real time, {args.jobs} job(s)')
    print(f'depth: {report.depth_frames} frames, aligned: {report.aligned_frames} frames')
    print(f'calibration: {report.calibration}')
    print(f'stage parameters: {report.params}')
    for path in report.outputs:
        print(f'wrote: {path}')
    return 0
