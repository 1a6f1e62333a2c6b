"""Fault injection, the CLI: every bad input is one line ``stereofas <cmd>: error: ...`` and
exit code 2, nothing half-written is left behind, and an existing output is never replaced
without ``--force`` (table-driven: each row builds one bad input and names the exact error)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from stereofas_ros.camera import default_rig_dir
from stereofas_ros.cli import main
from stereofas_ros.contract import MAX_TEXT_FILE_BYTES

RIG = default_rig_dir()
NOT_A_BAG = 'expected a rosbag2 folder (metadata.yaml and .mcap or .db3 files) at'


def camera_yaml(width, height):
    return (f'image_width: {width}\nimage_height: {height}\ncamera_name: ir\n'
            'camera_matrix: {rows: 3, cols: 3, data: [452, 0, 320, 0, 475, 200, 0, 0, 1]}\n'
            'distortion_model: plumb_bob\n'
            'distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}\n')


@pytest.fixture
def files(tmp_path):
    """Good inputs of `align` and `depth` in tmp_path: a 16-bit depth, an 8-bit IR, an RGB."""
    cv2.imwrite(str(tmp_path / 'depth.png'), np.full((400, 640), 500, np.uint16))
    cv2.imwrite(str(tmp_path / 'ir.png'), np.full((400, 640), 80, np.uint8))
    cv2.imwrite(str(tmp_path / 'rgb.png'), np.full((480, 640, 3), 90, np.uint8))
    return tmp_path


def align(t: Path, *extra: str, ir_info: str | Path = RIG / 'ir.yaml',
          extrinsics: str | Path = RIG / 'extrinsics.yaml', depth: str | Path | None = None,
          out: str | Path | None = None) -> list[str]:
    return ['align', '--depth', str(depth or t / 'depth.png'), '--ir-info', str(ir_info),
            '--rgb-info', str(RIG / 'rgb.yaml'), '--extrinsics', str(extrinsics),
            '--out', str(out or t / 'out' / 'aligned.png'), *extra]


def write(p: Path, data: bytes | str) -> Path:
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


def _existing(t: Path) -> list[str]:
    (t / 'out').mkdir()
    write(t / 'out' / 'aligned.png', b'old')
    return align(t)


def _symlinked_out(t: Path) -> list[str]:
    (t / 'out').mkdir()
    write(t / 'victim', b'victim')
    os.symlink(t / 'victim', t / 'out' / 'aligned.png')
    return align(t, '--force')


def _late_failure(t: Path) -> list[str]:  # the RGB is missing: found before anything is written
    return align(t, '--ir', str(t / 'ir.png'), '--rgb', str(t / 'nope.png'), '--out-rgbi',
                 str(t / 'out' / 'rgbi.png'))


def _bad_extrinsics(t: Path, text: str) -> list[str]:
    return align(t, extrinsics=write(t / 'ext.yaml', text))


CASES = [
    # (id, argv builder, the error after "stereofas <cmd>: error: ")
    ('ir-info not UTF-8', lambda t: align(t, ir_info=write(t / 'ir.yaml', b'image_width: \xff\n')),
     'expected UTF-8 text in'),
    ('ir-info binary', lambda t: align(t, ir_info=write(t / 'ir.yaml', bytes(range(256)))),
     'expected UTF-8 text in'),
    ('ir-info huge file', lambda t: align(t, ir_info=write(
        t / 'ir.yaml', '#' * (MAX_TEXT_FILE_BYTES + 10))),
     f'expected a calibration file of at most {MAX_TEXT_FILE_BYTES} bytes'),
    ('ir-info huge size', lambda t: align(t, ir_info=write(
        t / 'ir.yaml', camera_yaml(100000, 100000))),
     'expected an image size of at most 8192x8192, got 100000x100000'),
    ('ir-info a folder', lambda t: align(t, ir_info=t), 'expected a calibration file, got a'
     ' folder at'),
    ('ir-info missing', lambda t: align(t, ir_info=t / 'none.yaml'),
     'expected a readable calibration file, got no file at'),
    ('ir-info a list', lambda t: align(t, ir_info=write(t / 'ir.yaml', '[1, 2]')),
     'expected a YAML mapping in'),
    ('ir-info bad YAML', lambda t: align(t, ir_info=write(t / 'ir.yaml', 'a: {b')),
     'expected valid YAML in'),
    ('depth a folder', lambda t: align(t, depth=t), 'expected a 16-bit depth file, got a'
     ' folder at'),
    ('depth missing', lambda t: align(t, depth=t / 'none.png'),
     'expected a 16-bit depth file, got no file at'),
    ('depth 8-bit', lambda t: align(t, depth=t / 'ir.png'),
     'expected a uint16 16-bit depth in'),
    ('depth not an image', lambda t: align(t, depth=write(t / 'd.png', 'text')),
     'expected a readable 16-bit depth image, got'),
    ('out under a regular file', lambda t: align(t, out=write(t / 'f', 'x') / 'a.png'),
     'expected a folder at'),
    ('out exists', _existing, 'expected no existing output at'),
    ('out a symlink', _symlinked_out, 'expected no symlink at'),
    ('same output twice', lambda t: align(t, '--ir', str(t / 'ir.png'), '--out-ir',
                                          str(t / 'out' / 'aligned.png')),
     'expected different output paths, got'),
    ('late failure', _late_failure, 'expected a RGB file, got no file at'),
    ('extrinsics no rotation', lambda t: _bad_extrinsics(t, 'translation: [0, 0, 0]\n'),
     'expected rotation (9 numbers) and translation (3 numbers)'),
    ('extrinsics not a rotation', lambda t: _bad_extrinsics(
        t, 'rotation: [2, 0, 0, 0, 1, 0, 0, 0, 1]\ntranslation: [0, 0, 0]\n'),
     'expected a rotation matrix (R R^T = I, det R = 1), got |R R^T - I| = 3.00e+00'),
    ('extrinsics text', lambda t: _bad_extrinsics(
        t, 'rotation: [a, 0, 0, 0, 1, 0, 0, 0, 1]\ntranslation: [0, 0, 0]\n'),
     'expected numbers in rotation'),
    ('depth: out exists', lambda t: ['depth', '--speckle', str(t / 'ir.png'), '--reference',
                                     str(RIG / 'reference.png'), '--rig', str(RIG), '--out',
                                     str(write(t / 'old.png', b'old'))],
     'expected no existing output at'),
    ('depth: disparity under a file', lambda t: [
        'depth', '--speckle', str(t / 'ir.png'), '--rig', str(RIG), '--out', str(t / 'd.png'),
        '--disparity-out', str(write(t / 'f', 'x') / 'd.npy')], 'expected a folder at'),
    ('depth: speckle not an image', lambda t: [
        'depth', '--speckle', str(write(t / 's.png', b'\x89PNG broken')), '--rig', str(RIG),
        '--out', str(t / 'd.png')], 'expected a readable speckle image'),
    ('depth: projector binary', lambda t: [
        'depth', '--speckle', str(t / 'ir.png'), '--projector',
        str(write(t / 'p.yaml', bytes(range(128, 256)))), '--fx', '452', '--out',
        str(t / 'd.png')], 'expected UTF-8 text in'),
    ('preview: output exists', lambda t: ['preview', str(t), str(write(t / 'p.png', 'x'))],
     'expected no existing output at'),
    ('preview: not a bag', lambda t: ['preview', str(t), str(t / 'p.png')], NOT_A_BAG),
    ('bag info: random bytes', lambda t: ['bag', 'info', str(write(t / 'x.mcap',
                                                                os.urandom(4096)))],
     'x.mcap is not an MCAP file (bad magic at the start)'),
    ('bag info: empty folder', lambda t: ['bag', 'info', str(t)], NOT_A_BAG),
    ('process: not a bag', lambda t: ['process', str(t), str(t / 'o' / 'bag')], NOT_A_BAG),
    ('export: output a file', lambda t: ['export', str(t), str(write(t / 'o', 'x'))],
     'expected an output folder, got a file at'),
]


@pytest.mark.parametrize('name,build,error', CASES, ids=[c[0] for c in CASES])
def test_cli_fault(files, capsys, name, build, error):
    argv = build(files)
    before = {p: p.read_bytes() for p in files.rglob('*') if p.is_file() and not p.is_symlink()}
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith(f'stereofas {argv[0]}: error: '), err
    assert error in lines[0], err
    assert 'Traceback' not in err
    # nothing was replaced, and no output or temporary file was left behind
    after = {p for p in files.rglob('*') if p.is_file() and not p.is_symlink()}
    assert after == set(before), sorted(map(str, after ^ set(before)))
    assert all(p.read_bytes() == before[p] for p in after)


def test_force_replaces_atomically(files, capsys):
    (files / 'out').mkdir()
    write(files / 'out' / 'aligned.png', b'old')
    assert main(align(files, '--force')) == 0
    img = cv2.imread(str(files / 'out' / 'aligned.png'), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint16 and img.shape == (480, 640)
    assert sorted(p.name for p in (files / 'out').iterdir()) == ['aligned.png']


@pytest.mark.parametrize('exc,line', [
    (ValueError('boom\nsecond line'), 'stereofas align: error: ValueError: boom'),
    (MemoryError(), 'stereofas align: error: out of memory'),
    (PermissionError(13, 'Permission denied', '/x/y'),
     'stereofas align: error: /x/y: Permission denied'),
])
def test_unexpected_exception_is_one_line(files, capsys, monkeypatch, exc, line):
    import stereofas_ros.cli.align as cmd

    def boom(*_a, **_k):
        raise exc

    monkeypatch.setattr(cmd, 'DepthToColor', boom)
    assert main(align(files)) == 2
    assert capsys.readouterr().err.strip() == line
    assert not (files / 'out').exists()


def test_process_refuses_an_existing_output_and_force_replaces_it(tmp_path, capsys):
    from stereofas_ros.offline import record_synthetic_session
    from stereofas_ros.session import read_session_yaml

    bag = record_synthetic_session(tmp_path / 'in', 2)
    out = tmp_path / 'out' / 'bag'
    argv = ['process', str(bag), str(out), '--jobs', '1', '--no-progress']
    assert main(argv) == 0
    first = read_session_yaml(out.parent)[1]['processed']['time']
    capsys.readouterr()
    assert main(argv) == 2
    assert 'expected a new output bag path, got existing' in capsys.readouterr().err
    assert main([*argv, '--force']) == 0  # replaced once the new one is complete
    second = read_session_yaml(out.parent)[1]['processed']['time']
    assert second != first
    # a --force run that fails puts the old output back
    bad = write(tmp_path / 'p.yaml', bytes(range(128, 256)))
    capsys.readouterr()
    assert main([*argv, '--force', '--params', str(bad)]) == 2
    assert 'expected UTF-8 text in' in capsys.readouterr().err
    assert read_session_yaml(out.parent)[1]['processed']['time'] == second
    assert sorted(p.name for p in out.parent.iterdir()) == ['bag', 'calibration',
                                                            'session.yaml']
    capsys.readouterr()
    # never the input: its own session folder is refused even with --force
    assert main(['process', str(bag), str(bag.parent / 'bag2'), '--force']) == 2
    assert 'never replaces the input' in capsys.readouterr().err
    assert (bag / 'metadata.yaml').is_file() and (bag.parent / 'session.yaml').is_file()
