"""`stereofas dataset build | split` and FASDataset on a root of tiny synthetic sessions
(different subjects and materials, one damaged bag), built three ways: in this process
(--workers 1), on the LocalCluster default (the CLI), and on a real `dask scheduler` with two
`dask worker` processes on 127.0.0.1 started here."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from stereofas_ros.camera import default_rig_dir, load_rig
from stereofas_ros.cli import main as cli_main
from stereofas_ros.dataset import (
    MANIFEST_COLUMNS,
    FASDataset,
    build_dataset,
    find_sessions,
    split_sizes,
    split_subjects,
    write_report,
)
from stereofas_ros.offline import record_synthetic_session
from stereofas_ros.quality import FaceBox, box_from_mask, crop_face
from stereofas_ros.session import SessionMetadata
from stereofas_ros.sources import Material, SyntheticCamera, SyntheticConfig

REPO = Path(__file__).resolve().parents[1]
FRAMES = 2
# (folder, subject, material, distance m); the last one's bag is cut in half.
SESSIONS = [
    ('20261201T100000Z_s01', 's01', 'live', 0.5),
    ('20261201T100100Z_s01', 's01', 'print', 0.5),
    ('20261201T100200Z_s02', 's02', 'live', 0.6),
    ('20261201T100300Z_s03', 's03', 'resin_mask', 0.5),
    ('20261201T100400Z_s04', 's04', 'live', 0.5),
]
DAMAGED = SESSIONS[-1][0]
DASK_TIMEOUT = 120  # s, guard against a hang, not a performance assertion


def cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'stereofas_ros.cli', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, 'PYTHONPATH': _pythonpath()})


def _pythonpath() -> str:
    return os.pathsep.join([str(REPO), *filter(None, [os.environ.get('PYTHONPATH')])])


def record_root(root: Path, sessions=SESSIONS) -> Path:
    for folder, subject, material, distance in sessions:
        meta = SessionMetadata.create(subject_id=subject, attack_type=material,
                                      distance_m=distance, lighting='lab')
        record_synthetic_session(root / 'lab' / folder, FRAMES, metadata=meta,
                                 config=SyntheticConfig(material=Material(material),
                                                        distance_m=distance))
        if folder == DAMAGED:
            mcap = root / 'lab' / folder / 'bag' / 'bag.mcap'
            data = mcap.read_bytes()
            mcap.write_bytes(data[:len(data) // 2])
    return root


class DaskCluster:
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1, ended on close."""

    def __init__(self, folder: Path) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        bindir = Path(sys.executable).parent
        env = {**os.environ, 'PYTHONPATH': _pythonpath()}
        sched_file = folder / 'scheduler.json'
        self.procs = [subprocess.Popen(
            [str(bindir / 'dask'), 'scheduler', '--host', '127.0.0.1', '--port', '0',
             '--no-dashboard', '--scheduler-file', str(sched_file)],
            cwd=folder, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        try:
            deadline = time.monotonic() + DASK_TIMEOUT
            while not sched_file.is_file() and time.monotonic() < deadline:
                time.sleep(0.2)
            self.address = json.loads(sched_file.read_text())['address']
            for i in range(2):
                self.procs.append(subprocess.Popen(
                    [str(bindir / 'dask'), 'worker', self.address, '--nthreads', '1',
                     '--no-nanny', '--no-dashboard', '--host', '127.0.0.1',
                     '--name', f'w{i}', '--local-directory', str(folder / f'w{i}')],
                    cwd=folder, env=env, stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL))
            from distributed import Client

            with Client(self.address, timeout=DASK_TIMEOUT) as client:
                client.wait_for_workers(2, timeout=DASK_TIMEOUT)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for p in reversed(self.procs):
            p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture(scope='module')
def root(tmp_path_factory) -> Path:
    return record_root(tmp_path_factory.mktemp('sessions'))


@pytest.fixture(scope='module')
def built(root, tmp_path_factory):
    """The same root built three ways: {'here': summary, 'local': CLI result,
    'cluster': summary} with their OUT folders."""
    base = tmp_path_factory.mktemp('built')
    t0 = time.perf_counter()
    here = build_dataset(root, base / 'here', workers=1)
    t1 = time.perf_counter()
    local = cli('dataset', 'build', root, base / 'local', '--no-progress')
    t2 = time.perf_counter()
    cluster = DaskCluster(base / 'dask')
    t3 = time.perf_counter()
    try:
        remote = build_dataset(root, base / 'cluster', scheduler=cluster.address)
    finally:
        cluster.close()
    print(f'built in {t1 - t0:.1f} s here, {t2 - t1:.1f} s on the LocalCluster (CLI), cluster'
          f' up in {t3 - t2:.1f} s, built on it in {time.perf_counter() - t3:.1f} s')
    return {'here': (here, base / 'here'), 'local': (local, base / 'local'),
            'cluster': (remote, base / 'cluster')}


def sessions_csv(out: Path) -> dict[str, dict[str, str]]:
    with open(out / 'sessions.csv', newline='') as f:
        return {r['session']: r for r in csv.DictReader(f)}


def manifest_rows(out: Path) -> list[dict]:
    return pq.read_table(out / 'manifest.parquet').to_pylist()


def comparable(out: Path) -> list[dict]:
    """The manifest's rows with NaN as None (NaN != NaN)."""
    return [{k: None if isinstance(v, float) and np.isnan(v) else v for k, v in r.items()}
            for r in manifest_rows(out)]


# -------------------------------------------------------------------------------- build

def test_sessions_are_found_by_their_folders(root):
    names = [n for n, _ in find_sessions(root)]
    assert names == [f'lab/{s[0]}' for s in SESSIONS]


def test_the_same_manifest_every_way(built):
    outs = {k: v[1] for k, v in built.items()}
    ref = pq.read_table(outs['here'] / 'manifest.parquet')
    assert ref.column_names == list(MANIFEST_COLUMNS)
    assert ref.num_rows == FRAMES * (len(SESSIONS) - 1)
    for way in ('local', 'cluster'):
        assert pq.read_table(outs[way] / 'manifest.parquet').schema.equals(ref.schema), way
        assert comparable(outs[way]) == comparable(outs['here']), way
        assert (outs[way] / 'manifest.csv').read_bytes() == \
            (outs['here'] / 'manifest.csv').read_bytes(), way
    with open(outs['here'] / 'manifest.csv', newline='') as f:
        assert len(list(csv.DictReader(f))) == ref.num_rows


def test_the_damaged_session_is_reported_and_the_others_complete(built):
    local, out = built['local']
    assert local.returncode == 1, local.stdout + local.stderr
    assert 'Traceback' not in local.stderr
    damaged = f'lab/{DAMAGED}'
    assert f'stereofas dataset: error: {damaged}: ' in local.stderr
    assert '4 built, 0 unchanged (kept), 1 failed' in local.stdout
    for summary, _ in (built['here'], built['cluster']):
        assert [r.session for r in summary.failed] == [damaged]
    for _, out in built.values():
        rows = sessions_csv(out)
        assert len(rows) == len(SESSIONS)
        assert 'no MCAP footer' in rows[damaged]['status']
        assert rows[damaged]['frames'] == '0'
        for name, r in rows.items():
            if name != damaged:
                assert r['status'] == 'ok' and r['frames'] == str(FRAMES), r
                assert r['kept_frames'] == str(FRAMES)
        session_dirs = {p.name
                        for p in (out / 'sessions' / 'lab').iterdir()}
        assert session_dirs == {s[0] for s in SESSIONS}  # no .partial left behind


def test_a_second_run_does_no_work(built, root):
    _, out = built['here']
    parquet = out / 'sessions' / 'lab' / SESSIONS[0][0] / 'frames.parquet'
    before = parquet.stat().st_mtime_ns
    again = build_dataset(root, out, workers=1)
    assert again.reused == len(SESSIONS) and again.built == 0
    assert parquet.stat().st_mtime_ns == before
    assert comparable(out) == comparable(built['cluster'][1])


def test_only_what_changed_is_rebuilt_and_force_redoes_all(root, tmp_path):
    small = tmp_path / 'root'
    for folder, *_ in SESSIONS[1:3]:
        shutil.copytree(root / 'lab' / folder, small / folder)
    out = tmp_path / 'out'
    first = build_dataset(small, out, workers=1)
    assert first.built == 2
    ir_yaml = small / SESSIONS[1][0] / 'calibration' / 'ir.yaml'
    ir_yaml.write_text(ir_yaml.read_text() + '# edited\n')
    second = build_dataset(small, out, workers=1)
    assert (second.built, second.reused) == (1, 1)
    assert not [r for r in second.results if r.session == SESSIONS[1][0]][0].reused
    forced = build_dataset(small, out, workers=1, force=True)
    assert (forced.built, forced.reused) == (2, 0)
    record = (out / 'sessions' / SESSIONS[1][0] / 'build.yaml').read_text()
    assert 'fingerprint' in record and 'package_version' in record


def test_face_boxes_quality_and_crops_against_the_synthetic_truth(built):
    _, out = built['here']
    rows = {(r['session'], r['frame']): r for r in manifest_rows(out)}
    rig = load_rig(default_rig_dir())
    name, _, material, distance = SESSIONS[0]
    truth_frame = SyntheticCamera(rig, SyntheticConfig(material=Material(material),
                                                       distance_m=distance)).render(0)
    truth = box_from_mask(truth_frame.face_mask_rgb)
    r0, r1 = rows[(f'lab/{name}', 0)], rows[(f'lab/{name}', 1)]
    box = FaceBox(r0['box_x'], r0['box_y'], r0['box_w'], r0['box_h'])
    assert r0['face_found'] and box.iou(truth) >= 0.6
    assert (r1['box_x'], r1['box_w']) == (r0['box_x'], r0['box_w'])  # detected every 5th
    assert r0['face_distance_m'] == pytest.approx(distance, abs=0.03)
    assert 0.8 < r0['depth_valid'] <= 1.0
    assert r0['distance_m'] == distance and r0['lighting'] == 'lab'
    depth = cv2.imread(str(out / r0['depth']), cv2.IMREAD_UNCHANGED)
    crop = cv2.imread(str(out / r0['crop_depth']), cv2.IMREAD_UNCHANGED)
    assert crop.shape == (112, 112) and crop.dtype == np.uint16
    np.testing.assert_array_equal(crop, crop_face(depth, box, 112, nearest=True))
    centre = crop[40:72, 40:72]
    assert np.median(centre[centre > 0]) / 1000 == pytest.approx(distance, abs=0.03)
    rgb_crop = cv2.imread(str(out / r0['crop_rgb']))
    assert rgb_crop.shape == (112, 112, 3)
    # the flat print is not found by the detector: no box, no crops, NaN figures
    p = rows[(f'lab/{SESSIONS[1][0]}', 0)]
    assert not p['face_found'] and p['crop_rgb'] == '' and np.isnan(p['sharpness'])
    m = rows[(f'lab/{SESSIONS[3][0]}', 0)]  # the resin mask is
    assert m['face_found'] and m['crop_ir']


def test_min_quality_leaves_frames_out(built, root, capsys):
    _, out = built['here']
    kept = build_dataset(root, out, workers=1, min_quality={'depth_valid': 0.5})
    faces = sum(r['face_found'] for r in manifest_rows(built['cluster'][1]))
    assert kept.frames == faces and kept.dropped == FRAMES * (len(SESSIONS) - 1) - faces
    assert kept.reused == len(SESSIONS)
    code = cli_main(['dataset', 'build', str(root), str(out), '--workers', '1', '--no-progress',
                     '--min-quality', 'depth_valid=0.5', '--min-quality', 'sharpness=0'])
    printed = capsys.readouterr()
    assert code == 1 and f'{kept.dropped} left out by --min-quality' in printed.out
    assert cli_main(['dataset', 'build', str(root), str(out), '--min-quality', 'sharp']) == 2
    assert 'expected --min-quality FIGURE=VALUE' in capsys.readouterr().err
    assert cli_main(['dataset', 'build', str(root), str(out), '--min-quality', 'glare=1']) == 2
    assert 'expected a --min-quality figure' in capsys.readouterr().err
    build_dataset(root, out, workers=1)  # back to the full manifest for the other tests


def test_bad_arguments_are_one_clear_error(tmp_path, capsys):
    assert cli_main(['dataset', 'build', str(tmp_path / 'none'), str(tmp_path / 'o')]) == 2
    assert 'stereofas dataset: error: expected a folder of sessions' in capsys.readouterr().err
    (tmp_path / 'empty').mkdir()
    assert cli_main(['dataset', 'build', str(tmp_path / 'empty'), str(tmp_path / 'o'),
                     '--workers', '1', '--no-progress']) == 2
    assert 'expected session folders' in capsys.readouterr().err
    assert cli_main(['dataset', 'split', str(tmp_path / 'empty'), '--ratios', '0.5,0.5']) == 2
    assert 'expected three ratios' in capsys.readouterr().err


# ------------------------------------------------------------------------------- splits

def test_split_is_subject_disjoint_and_deterministic(built, capsys):
    _, out = built['here']
    assert cli_main(['dataset', 'split', str(out), '--seed', '7']) == 0
    proto = out / 'protocols'
    first = {p.relative_to(proto): p.read_bytes() for p in proto.rglob('*.csv')}
    assert cli_main(['dataset', 'split', str(out), '--seed', '7']) == 0
    assert {p.relative_to(proto): p.read_bytes() for p in proto.rglob('*.csv')} == first
    capsys.readouterr()
    split = {s: FASDataset(out, s, ('depth',)) for s in ('train', 'dev', 'test')}
    subjects = {s: {r['subject_id'] for r in d.rows} for s, d in split.items()}
    assert subjects['train'] and subjects['dev'] and subjects['test']
    assert not (subjects['train'] & subjects['dev'] or subjects['train'] & subjects['test']
                or subjects['dev'] & subjects['test'])
    assert sum(len(d) for d in split.values()) == len(manifest_rows(out))
    assert {p.name for p in proto.iterdir()} == {'grandtest', 'loo_print', 'loo_resin_mask'}
    loo = {s: FASDataset(out, s, ('rgb',), protocol='loo_print').rows for s in
           ('train', 'dev', 'test')}
    assert all(r['attack_type'] != 'print' for s in ('train', 'dev') for r in loo[s])
    assert {r['attack_type'] for r in loo['test']} <= {'live', 'print'}


def test_split_subjects_stratifies_attack_types():
    rng = np.random.default_rng(3)
    attacks_of = {f's{i:02d}': {'live'} | ({'print'} if i % 2 else set())
                  | ({'replay'} if i % 5 == 0 else set()) | ({'silicone_mask'} if i < 3 else set())
                  for i in range(20)}
    a = split_subjects(attacks_of, (0.6, 0.2, 0.2), seed=1)
    assert (len(a.train), len(a.dev), len(a.test)) == (12, 4, 4)
    assert not set(a.train) & set(a.dev) and not set(a.dev) & set(a.test)
    assert set(a.train) | set(a.dev) | set(a.test) == set(attacks_of)
    for attack in ('live', 'print', 'replay', 'silicone_mask'):  # silicone: 3 subjects
        for part in (a.train, a.dev, a.test):
            assert any(attack in attacks_of[s] for s in part), (attack, part)
    assert split_subjects(attacks_of, (0.6, 0.2, 0.2), seed=1) == a
    others = {split_subjects(attacks_of, (0.6, 0.2, 0.2), seed=int(s)).test
              for s in rng.integers(0, 1000, 5)}
    assert len(others | {a.test}) > 1
    assert split_sizes(3, (0.6, 0.2, 0.2)) == [1, 1, 1]
    assert split_sizes(10, (0.7, 0.3, 0.0)) == [7, 3, 0]


# ------------------------------------------------------------------------ loader, report

def test_fas_dataset_gives_arrays_and_labels(built):
    _, out = built['here']
    every = FASDataset(out, 'all', ('rgb', 'ir', 'depth'))
    assert len(every) == FRAMES * (len(SESSIONS) - 1)
    item = every[0]
    assert item['rgb'].shape == (480, 640, 3) and item['rgb'].dtype == np.uint8
    assert item['ir'].shape == (480, 640) and item['depth'].dtype == np.uint16
    assert item['label'] == int(item['attack_type'] == 'live')
    assert list(every.labels) == [int(r['attack_type'] == 'live') for r in every.rows]
    crops = FASDataset(out, 'all', ('rgb', 'depth'), crops=True)
    assert len(crops) == sum(r['face_found'] for r in every.rows) > 0
    assert crops[-1]['rgb'].shape == (112, 112, 3)
    with pytest.raises(IndexError):
        every[len(every)]
    with pytest.raises(Exception, match='modalities'):
        FASDataset(out, 'all', ('thermal',))


def test_report_is_a_static_page_with_its_charts(built):
    _, out = built['here']
    write_report(out)
    page = (out / 'report.html').read_text()
    charts = [line.split('src="')[1].split('"')[0] for line in page.splitlines()
              if '<img src="' in line]
    assert {'charts/attack.png', 'charts/quality.png', 'charts/contact_sheet.png'} <= set(charts)
    for rel in charts:
        img = cv2.imread(str(out / rel))
        assert img is not None and img.shape[0] > 100 and img.std() > 1, rel
    assert DAMAGED in page and 'no MCAP footer' in page
