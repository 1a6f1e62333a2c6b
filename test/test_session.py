"""Session metadata, session folders, session.yaml and the calibration copy."""

from __future__ import annotations

import os
import stat
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from stereofas_ros.errors import SessionError
from stereofas_ros.session import (
    AttackType,
    SessionMetadata,
    copy_calibration,
    create_session_dir,
    load_metadata,
    read_session_yaml,
    session_folder_name,
    write_session_yaml,
)

T0 = datetime(2026, 12, 12, 5, 20, 12, tzinfo=timezone.utc)


def mode_of(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def meta(**kw) -> SessionMetadata:
    base = {'subject_id': 'subject-01', 'attack_type': 'live'}
    base.update(kw)
    return SessionMetadata.create(**base)


@pytest.fixture
def loose_umask():
    old = os.umask(0o000)  # the worst case: nothing masked
    try:
        yield
    finally:
        os.umask(old)


# ------------------------------------------------------------------------------ metadata

def test_attack_types_are_the_contracted_values():
    assert [a.value for a in AttackType] == [
        'live', 'print', 'replay', 'paper_mask', 'silicone_mask', 'resin_mask', 'other']


def test_create_valid_metadata_and_round_trip():
    md = meta(attack_type='silicone_mask', pai_id='mask_07', lighting='office, 500 lx',
              distance_m=0.45, operator='Dr. Müller', notes='line one\n\tline two')
    assert md.attack_type is AttackType.SILICONE_MASK
    d = md.to_dict()
    assert d['attack_type'] == 'silicone_mask'
    assert SessionMetadata.from_dict(d) == md
    assert SessionMetadata.from_yaml(md.to_yaml()) == md
    assert yaml.safe_load(md.to_yaml())['distance_m'] == 0.45


def test_create_accepts_enum_and_int_distance():
    md = meta(attack_type=AttackType.PRINT, distance_m=1)
    assert md.attack_type is AttackType.PRINT
    assert isinstance(md.distance_m, float) and md.distance_m == 1.0


@pytest.mark.parametrize('bad', ['../x', 'a/b', '.hidden', 'a\x00b', '\n', '', '..',
                                 'a..b', 'a\\b', '/abs', 'x' * 65, 'sp ace', 'tab\t',
                                 '-leading', 'ümlaut', 'a\nb', 'ok\n'])
def test_subject_id_refuses_path_escapes_and_odd_characters(bad):
    with pytest.raises(SessionError, match='subject_id'):
        meta(subject_id=bad)


@pytest.mark.parametrize('good', ['s1', 'subject-01', 'A.b_c-9', 'x' * 64, '0'])
def test_subject_id_accepts_whitelist(good):
    assert meta(subject_id=good).subject_id == good


@pytest.mark.parametrize('bad', ['../x', 'a/b', '.hidden', 'a\x00b'])
def test_pai_id_refuses_path_escapes_but_may_be_empty(bad):
    assert meta(pai_id='').pai_id == ''
    with pytest.raises(SessionError, match='pai_id'):
        meta(pai_id=bad)


@pytest.mark.parametrize('kw, match', [
    ({'attack_type': 'deepfake'}, 'attack type'),
    ({'attack_type': 3}, 'attack type'),
    ({'distance_m': -0.1}, 'distance_m'),
    ({'distance_m': float('nan')}, 'distance_m'),
    ({'distance_m': float('inf')}, 'distance_m'),
    ({'distance_m': '1.0'}, 'distance_m'),
    ({'distance_m': True}, 'distance_m'),
    ({'notes': 'bell\x07'}, 'notes'),
    ({'notes': 'nul\x00'}, 'notes'),
    ({'notes': 'x' * 2001}, 'notes'),
    ({'lighting': 'two\nlines'}, 'lighting'),
    ({'operator': 'esc\x1b[31m'}, 'operator'),
    ({'operator': 7}, 'operator'),
    ({'colour': 'red'}, 'unknown'),
])
def test_invalid_metadata_is_refused_with_a_reason(kw, match):
    with pytest.raises(SessionError, match=match):
        meta(**kw)


def test_missing_required_fields_and_direct_construction():
    with pytest.raises(SessionError, match='attack_type'):
        SessionMetadata.create(subject_id='s1')
    with pytest.raises(SessionError, match='expected'):
        SessionMetadata('s1', 'live').validate()  # type: ignore[arg-type]
    with pytest.raises(SessionError, match='mapping'):
        SessionMetadata.from_dict(['s1'])  # type: ignore[arg-type]


def test_notes_length_limit_is_inclusive():
    assert len(meta(notes='x' * 2000).notes) == 2000


def test_metadata_is_frozen():
    md = meta()
    with pytest.raises(AttributeError):
        md.subject_id = '../x'  # type: ignore[misc]


@given(st.text(max_size=80))
def test_any_accepted_subject_id_stays_one_plain_path_component(text):
    try:
        md = meta(subject_id=text)
    except SessionError:
        return
    name = session_folder_name(T0, md.subject_id)
    assert Path(name).name == name
    assert name.split('_', 1)[1] == text
    assert not text.startswith('.') and '..' not in text and '/' not in text
    assert text.isascii() and text.isprintable()


# ------------------------------------------------------------------------------ folders

def test_folder_name_is_utc_and_sortable():
    assert session_folder_name(T0, 'subject-01') == '20261212T052012Z_subject-01'
    east = T0.astimezone(timezone(timedelta(hours=9)))
    assert session_folder_name(east, 'subject-01') == '20261212T052012Z_subject-01'
    later = session_folder_name(T0 + timedelta(seconds=1), 'a')
    assert session_folder_name(T0, 'z') < later


def test_folder_name_refuses_naive_time_and_bad_subject():
    with pytest.raises(SessionError, match='timezone-aware'):
        session_folder_name(datetime(2026, 1, 1), 's1')
    with pytest.raises(SessionError, match='subject_id'):
        session_folder_name(T0, '../x')


def test_create_session_dir_permissions_and_location(tmp_path, loose_umask):
    out = tmp_path / 'new' / 'recordings'
    d = create_session_dir(out, meta(), T0)
    assert d == out / '20261212T052012Z_subject-01'
    assert d.is_dir() and list(d.iterdir()) == []
    assert mode_of(d) == 0o700
    assert mode_of(out) == 0o700
    assert d.resolve().parent == out.resolve()


def test_create_session_dir_is_0700_under_a_strict_umask(tmp_path):
    old = os.umask(0o377)  # mkdir alone would give 0400
    try:
        d = create_session_dir(tmp_path / 'out', meta(), T0)
    finally:
        os.umask(old)
    assert mode_of(d) == 0o700
    assert mode_of(tmp_path / 'out') == 0o700
    p = write_session_yaml(d, meta(), {})
    assert mode_of(p) == 0o600
    cal = copy_calibration([p], d)
    assert mode_of(d / 'calibration') == 0o700 and mode_of(cal[0]) == 0o600


def test_create_session_dir_never_reuses_a_folder(tmp_path):
    md = meta()
    first = create_session_dir(tmp_path, md, T0)
    (first / 'keep.txt').write_text('old data')
    second = create_session_dir(tmp_path, md, T0)
    third = create_session_dir(tmp_path, md, T0)
    assert second.name == first.name + '_2'
    assert third.name == first.name + '_3'
    assert (first / 'keep.txt').read_text() == 'old data'
    assert list(second.iterdir()) == []


def test_create_session_dir_skips_an_existing_file_or_symlink(tmp_path):
    md = meta()
    outside = tmp_path / 'outside'
    outside.mkdir()
    out = tmp_path / 'out'
    out.mkdir()
    (out / '20261212T052012Z_subject-01').symlink_to(outside)
    d = create_session_dir(out, md, T0)
    assert d.name == '20261212T052012Z_subject-01_2'
    assert d.resolve().parent == out.resolve()
    assert list(outside.iterdir()) == []


def test_create_session_dir_output_is_a_file(tmp_path):
    f = tmp_path / 'file'
    f.write_text('x')
    with pytest.raises(SessionError, match='output folder'):
        create_session_dir(f, meta(), T0)


# ------------------------------------------------------------------------- session.yaml

def test_write_session_yaml_mode_content_and_round_trip(tmp_path, loose_umask):
    md = meta(attack_type='replay', pai_id='tablet-3', notes='a: b\n# not a comment')
    d = create_session_dir(tmp_path, md, T0)
    extra = {
        'start_time': T0,
        'stop_time': T0 + timedelta(seconds=12),
        'topics': ('/camera/rgb/image_raw', '/camera/ir/image_raw'),
        'counts': {'/camera/rgb/image_raw': 360},
        'drops': {'/camera/rgb/image_raw': 2},
        'calibration_files': [d / 'calibration' / 'rgb.yaml'],
        'bag': 'bag',
    }
    p = write_session_yaml(d, md, extra)
    assert p == d / 'session.yaml'
    assert mode_of(p) == 0o600
    assert [x.name for x in d.iterdir()] == ['session.yaml']  # no temp file, no .bak
    doc = yaml.safe_load(p.read_text())
    assert doc['metadata']['attack_type'] == 'replay'
    assert doc['start_time'] == '2026-12-12T05:20:12Z'
    assert doc['counts'] == {'/camera/rgb/image_raw': 360}
    assert doc['calibration_files'] == [str(d / 'calibration' / 'rgb.yaml')]
    md2, extra2 = read_session_yaml(d)
    assert md2 == md
    assert extra2['drops'] == {'/camera/rgb/image_raw': 2}
    assert extra2['topics'] == list(extra['topics'])
    assert load_metadata(p) == md


def test_write_session_yaml_replaces_atomically(tmp_path):
    md = meta()
    write_session_yaml(tmp_path, md, {'counts': {'a': 1}})
    write_session_yaml(tmp_path, md, {'counts': {'a': 2}})
    assert read_session_yaml(tmp_path)[1]['counts'] == {'a': 2}
    assert sorted(x.name for x in tmp_path.iterdir()) == ['session.yaml']


def test_write_session_yaml_refuses_bad_extra(tmp_path):
    with pytest.raises(SessionError, match='metadata'):
        write_session_yaml(tmp_path, meta(), {'metadata': {}})
    with pytest.raises(SessionError, match='plain data'):
        write_session_yaml(tmp_path, meta(), {'x': object()})
    assert not (tmp_path / 'session.yaml').exists()


def test_read_session_yaml_errors(tmp_path):
    with pytest.raises(SessionError, match='readable'):
        read_session_yaml(tmp_path / 'missing.yaml')
    p = tmp_path / 'session.yaml'
    p.write_text('metadata: {subject_id: "../x", attack_type: live}\n')
    with pytest.raises(SessionError, match='subject_id'):
        read_session_yaml(p)


# -------------------------------------------------------------------------- calibration

def test_copy_calibration(tmp_path, loose_umask):
    src = tmp_path / 'rig'
    src.mkdir()
    files = {'ir.yaml': b'ir: 1\n', 'rgb.yaml': b'rgb: 2\n', 'reference.png': b'\x89PNG\r\n'}
    for name, data in files.items():
        (src / name).write_bytes(data)
        os.chmod(src / name, 0o644)
    other = tmp_path / 'other'
    other.mkdir()
    (other / 'ir.yaml').write_bytes(b'ir: other\n')
    session = tmp_path / 'session'
    session.mkdir()
    given_files = [src / 'ir.yaml', src / 'missing.yaml', src / 'rgb.yaml', src,
                   str(src / 'reference.png'), other / 'ir.yaml']
    copied = copy_calibration(given_files, session)
    cal = session / 'calibration'
    assert [p.name for p in copied] == ['ir.yaml', 'rgb.yaml', 'reference.png', 'ir_2.yaml']
    assert all(p.parent == cal for p in copied)
    assert mode_of(cal) == 0o700
    for p in copied:
        assert mode_of(p) == 0o600
    for name, data in files.items():
        assert (cal / name).read_bytes() == data
    assert (cal / 'ir_2.yaml').read_bytes() == b'ir: other\n'
    assert sorted(x.name for x in cal.iterdir()) == sorted(p.name for p in copied)


def test_copy_calibration_nothing_to_copy(tmp_path):
    assert copy_calibration([tmp_path / 'nope.yaml'], tmp_path) == []
    assert (tmp_path / 'calibration').is_dir()
