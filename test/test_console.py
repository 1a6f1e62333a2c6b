"""The operator console without ROS: the form checked by the recorder's validator, the
protocol walk, the live views and hints from images of known content, today's sessions, and
the HTTP / WebSocket side against a fake backend (a slow viewer holds nobody up)."""

from __future__ import annotations

import asyncio
import json
import os
from datetime import datetime, timedelta, timezone

import cv2
import numpy as np
import pytest
from aiohttp import WSMsgType
from aiohttp.test_utils import TestClient, TestServer
from console_helpers import FakeBackend, images, write_session

from stereofas_ros.console import (
    VIEWS,
    Console,
    SessionIndex,
    check_form,
    decode_image,
    finished_metadata,
    frame_hints,
    from_quality,
    list_sessions,
    make_app,
    parse_protocol,
    render_view,
    simple_hints,
    status_rows,
)
from stereofas_ros.console.views import SCALE_H
from stereofas_ros.errors import SessionError
from stereofas_ros.session import SessionMetadata, write_session_yaml

PROTOCOL = {'name': 'spring', 'required': ['operator'], 'steps': [
    {'attack_type': 'live', 'lighting': 'office', 'distance_m': 0.5, 'duration_s': 0.3},
    {'attack_type': 'print', 'pai_id': 'print-01', 'lighting': 'office', 'distance_m': 0.5},
]}


# ------------------------------------------------------------------------------- the form

def test_the_form_gives_the_recorders_reason_per_field():
    r = check_form({'subject_id': '../etc', 'attack_type': 'deepfake', 'distance_m': 'far',
                    'notes': 'ok'})
    assert not r.ok
    assert set(r.errors) == {'subject_id', 'attack_type', 'distance_m'}
    assert 'A-Z a-z 0-9' in r.errors['subject_id']
    assert 'silicone_mask' in r.errors['attack_type']  # the choices are listed
    assert 'distance_m to be a number' in r.errors['distance_m']
    assert check_form({'attack_type': 'live'}).errors == {
        'subject_id': 'expected subject_id, got none'}
    assert 'unknown' in check_form({'subject_id': 's', 'attack_type': 'live', 'x': 1}).errors['']
    good = check_form({'subject_id': 's-01', 'attack_type': 'print', 'distance_m': '0.45',
                       'pai_id': 'p1', 'operator': 'ann', 'lighting': '', 'notes': 'a\nb'})
    assert good.ok and good.metadata == SessionMetadata.create(
        subject_id='s-01', attack_type='print', distance_m=0.45, pai_id='p1', operator='ann',
        notes='a\nb')


# --------------------------------------------------------------------------- the protocol

def test_the_protocol_refuses_bad_steps_with_the_step_number():
    with pytest.raises(SessionError, match='step 2: expected a pai_id for attack print'):
        parse_protocol({'steps': [{'attack_type': 'live'}, {'attack_type': 'print'}]})
    with pytest.raises(SessionError, match='step 1: expected duration_s'):
        parse_protocol({'steps': [{'attack_type': 'live', 'duration_s': -1}]})
    with pytest.raises(SessionError, match='step 1: expected keys'):
        parse_protocol({'steps': [{'attack_type': 'live', 'colour': 'red'}]})
    with pytest.raises(SessionError, match='non-empty list of steps'):
        parse_protocol({'steps': []})


def test_the_protocol_walk_marks_done_steps_and_refuses_incomplete_metadata(tmp_path):
    p = parse_protocol(PROTOCOL)
    with pytest.raises(SessionError, match='step 1 is incomplete: expected operator'):
        p.step_metadata(0, {'subject_id': 's-01'})
    with pytest.raises(SessionError, match='incomplete: expected subject_id, operator'):
        p.step_metadata(1, {'notes': 'x'})
    md = p.step_metadata(1, {'subject_id': 's-01', 'operator': 'ann',
                             'attack_type': 'live'})  # the step's own fields win
    assert (md.attack_type.value, md.pai_id, md.distance_m) == ('print', 'print-01', 0.5)
    write_session(tmp_path, md)
    write_session(tmp_path, p.step_metadata(0, {'subject_id': 's-01', 'operator': 'a'}),
                  stopped=False)  # still recording (or crashed): not done
    write_session(tmp_path, p.step_metadata(0, {'subject_id': 's-02', 'operator': 'a'}))
    recorded = finished_metadata(list_sessions(tmp_path, day=''))
    assert p.done('s-01', recorded) == [False, True]
    assert p.done('s-02', recorded) == [True, False]
    assert p.done('s-03', recorded) == [False, False]


def test_todays_sessions_are_listed_newest_first_with_their_counts(tmp_path):
    md = SessionMetadata.create(subject_id='s-01', attack_type='live')
    yesterday = datetime.now(timezone.utc) - timedelta(days=1)
    write_session(tmp_path, md, start=yesterday)
    a = write_session(tmp_path, md, start=datetime.now(timezone.utc) - timedelta(seconds=5))
    b = write_session(tmp_path, md)
    (tmp_path / 'not-a-session').mkdir()
    rows = list_sessions(tmp_path)
    assert [r['name'] for r in rows] == [b.name, a.name]
    assert rows[0]['messages'] == 7 and rows[0]['dropped'] == 1
    assert rows[0]['metadata']['subject_id'] == 's-01'
    assert len(list_sessions(tmp_path, day='')) == 3
    index = SessionIndex()
    assert index.sessions(tmp_path)[0]['stopped'] is not None
    os.utime(b / 'session.yaml', ns=(1, 1))  # a changed file is read again ...
    write_session_yaml(b, md, {'started': 'then'})  # ... (this one is still recording)
    assert index.sessions(tmp_path)[0]['stopped'] is None


# ---------------------------------------------------------------------- views and hints

def test_views_are_drawn_from_the_serialized_images():
    arrays = {t: decode_image(raw) for t, raw in images(3).items()}
    rgb = render_view('rgb', arrays)
    assert rgb.shape == (120, 160, 3) and int(rgb[0, 0, 0]) == 30
    ir = render_view('ir', arrays)
    assert ir[0, 0, 0] == 0 and ir[0, -1, 0] == 250  # 10-bit 1000 -> 8-bit 250
    depth = render_view('depth', arrays)
    assert depth.shape == (120 + SCALE_H, 160, 3)  # the scale strip under the image
    near, far = depth[60, 80].astype(int), depth[5, 5].astype(int)
    assert near[0] > near[2] and far[2] > far[0]  # turbo: near red, far blue
    overlay = render_view('overlay', arrays)
    assert overlay.shape == (120, 160, 3)
    assert not np.array_equal(overlay, rgb)  # IR and depth are in it
    assert render_view('overlay', {}) is None
    small = render_view('depth', arrays, width=80)  # drawn after scaling down
    assert small.shape == (60 + SCALE_H, 80, 3)
    assert np.array_equal(small[30, 40], depth[60, 80])  # nearest: no invalid 0 mixed in


def test_simple_hints_give_the_centre_distance_and_exposure():
    depth = np.full((90, 90), 2000, np.uint16)
    depth[30:60, 30:60] = 450
    h = simple_hints(None, np.full((90, 90), 10, np.uint8), depth)
    assert h['distance_m'] == pytest.approx(0.45)
    assert h['exposure'] == 'dark' and 'image too dark' in h['messages']
    h = simple_hints(np.full((9, 9, 3), 120, np.uint8), None, np.zeros((9, 9), np.uint16))
    assert h['exposure'] == 'ok' and h['distance_m'] is None
    assert 'no depth in the image centre' in h['messages']
    far = simple_hints(None, None, np.full((9, 9), 1500, np.uint16))
    assert 'too far (1.50 m): come closer' in far['messages']
    ir10 = simple_hints(None, np.full((9, 9), 900, np.uint16), None)  # 10-bit: 225 of 255
    assert ir10['exposure'] == 'bright'


def test_quality_figures_become_the_same_hints():
    nan = float('nan')

    class Quality:  # the fields of quality.FrameQuality
        def __init__(self, box, **kw):
            self.box = box
            for k in ('sharpness', 'rgb_mean', 'rgb_clipped', 'ir_mean', 'ir_saturated',
                      'ir_dark', 'distance_m', 'depth_valid'):
                setattr(self, k, kw.get(k, nan))

    fallback = {'distance_m': 0.6, 'exposure': 'ok'}
    h = from_quality(Quality(None), fallback)
    assert h['source'] == 'quality' and h['face'] is False
    assert h['messages'] == ['no face in view']  # distance and exposure: the fallback's
    h = from_quality(Quality((1, 2, 3, 4), sharpness=12.5, rgb_mean=0.1, rgb_clipped=0.0,
                             distance_m=0.2, ir_saturated=0.2))
    assert h['face'] is True and h['sharpness'] == 12.5
    assert h['messages'] == ['too close (0.20 m): step back', 'image too dark',
                             'IR saturated on the face']


def test_hints_from_the_quality_package_when_it_is_there():
    pytest.importorskip('stereofas_ros.quality', reason='no quality package on this branch')
    arrays = {t: decode_image(raw) for t, raw in images(3).items()}
    h = frame_hints(arrays)
    assert h['source'] == 'quality' and h['face'] is False  # a flat image has no face
    assert h['distance_m'] == pytest.approx(0.3)  # the simple centre median fills in


def test_status_rows_colour_levels_and_mark_old_ones_stale():
    rows = status_rows(FakeBackend.latest_statuses(None))  # type: ignore[arg-type]
    assert [(r['name'], r['level']) for r in rows] == [
        ('acquisition: rgb/image_raw', 'WARN'), ('old: ir/image_raw', 'STALE')]
    assert rows[0]['rate_hz'] == '20.0'


# ------------------------------------------------------------------------ HTTP and views

def _serve(console, token=None):
    return TestClient(TestServer(make_app(console, token)))


def test_http_form_start_countdown_stop_and_sessions(tmp_path):
    backend = FakeBackend(tmp_path)
    console = Console(backend, parse_protocol(PROTOCOL), fps=20.0)

    async def run():
        async with _serve(console) as c:
            page = await c.get('/')
            assert page.status == 200 and 'name="subject_id"' in await page.text()
            assert (await c.get('/static/console.js')).status == 200
            assert (await c.get('/static/../app.py')).status == 404
            r = await c.post('/api/validate', json={'form': {'subject_id': 'a b',
                                                             'attack_type': 'live'}})
            assert 'subject_id' in (await r.json())['errors']
            r = await c.post('/api/start', json={'form': {'subject_id': '', 'attack_type':
                                                          'live'}})
            assert r.status == 400 and 'subject_id' in (await r.json())['errors']
            r = await c.post('/api/start', json={'form': {'subject_id': 's-01'}, 'step': 0})
            assert r.status == 400 and 'incomplete: expected operator' in (
                await r.json())['error']
            assert backend.started == []  # nothing reached the recorder
            form = {'subject_id': 's-01', 'operator': 'ann', 'notes': 'first'}
            r = await c.post('/api/start', json={'form': form, 'step': 0})
            assert r.status == 200, await r.text()
            state = await (await c.get('/api/state')).json()
            assert state['recording']['step'] == 0
            assert 0 < state['recording']['remaining_s'] <= 0.3
            r = await c.post('/api/start', json={'form': form, 'step': 1})
            assert r.status == 409  # one session at a time
            await asyncio.sleep(0.6)  # the step's 0.3 s duration stops it
            state = await (await c.get('/api/state?subject_id=s-01')).json()
            assert state['recording'] is None
            assert state['last']['messages'] == 12 and state['last']['dropped'] == 2
            assert [s['done'] for s in state['protocol']['steps']] == [True, False]
            md = backend.started[0]
            assert (md.subject_id, md.attack_type.value, md.lighting, md.operator,
                    md.notes) == ('s-01', 'live', 'office', 'ann', 'first')
            r = await c.post('/api/start', json={'form': {**form, 'attack_type': 'replay',
                                                          'pai_id': 'tab-1'}})
            assert r.status == 200  # manual: runs until stopped
            assert (await (await c.get('/api/state')).json())['recording']['remaining_s'] \
                is None
            r = await c.post('/api/stop')
            assert r.status == 200 and (await r.json())['topics']['/camera/rgb/image_raw']
            assert (await c.post('/api/stop')).status == 409
            sessions = (await (await c.get('/api/sessions')).json())['sessions']
            assert [s['metadata']['attack_type'] for s in sessions] == ['replay', 'live']
            bad = await c.get('/api/sessions/..%2F..%2Fetc/preview.png')
            assert bad.status == 404
            jpeg = await c.get('/api/frame/depth.jpg')
            assert jpeg.status == 200
            img = cv2.imdecode(np.frombuffer(await jpeg.read(), np.uint8), cv2.IMREAD_COLOR)
            assert img.shape[0] == 120 + SCALE_H

    asyncio.run(run())


def test_a_token_is_required_when_given(tmp_path):
    console = Console(FakeBackend(tmp_path))

    async def run():
        async with _serve(console, token='s3cret') as c:
            assert (await c.get('/')).status == 403
            assert (await c.get('/api/state?token=wrong')).status == 403
            r = await c.get('/?token=s3cret')
            assert r.status == 200
            assert (await c.get('/api/state')).status == 200  # the cookie it set

    asyncio.run(run())


def test_a_slow_viewer_skips_frames_and_holds_nobody_up(tmp_path):
    """Large (noise) frames at 20 views/s: a viewer that never acks (nor reads) gets its
    first frames only, then is skipped; one that acks what it got keeps getting new frames
    (every one rendered, or close), and the renderer keeps going."""
    console = Console(FakeBackend(tmp_path, noise=True, size=(480, 640)), fps=20.0)

    async def run():
        async with _serve(console) as c:
            slow = await c.ws_connect('/ws')  # never reads
            fast = await c.ws_connect('/ws')
            got = {v: 0 for v in VIEWS}
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            while loop.time() - t0 < 2.0:
                msg = await fast.receive(timeout=5)
                if msg.type == WSMsgType.BINARY:
                    got[list(VIEWS)[msg.data[0]]] += 1
                    await fast.send_str('{"ack": 1}')
                else:
                    assert 'recording' in json.loads(msg.data)
            stats = console.live.stats
            assert stats.rendered >= 5, stats
            assert min(got.values()) >= stats.rendered - 2, (got, stats)
            # the slow one got one frame per view, then nothing: it is behind by every later
            # one, the fast one by the few just drawn
            slow_behind, fast_behind = console.live.behind()
            assert slow_behind >= (stats.rendered - 2) * len(VIEWS), (got, stats)
            assert fast_behind <= 2 * len(VIEWS), (got, stats)
            await slow.close()
            await fast.close()

    asyncio.run(run())


def test_command_line_checks():
    import argparse

    from stereofas_ros.errors import StereofasError
    from stereofas_ros.ros.console_main import acquisition_params, add_arguments, is_loopback

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(['--output-dir', '/tmp/s', '--param', 'fps=15', '--param',
                         'synthetic.material=print'])
    assert acquisition_params(args) == {'output_dir': '/tmp/s', 'synthetic.loop_frames': 60,
                                        'fps': 15, 'synthetic.material': 'print'}
    with pytest.raises(StereofasError, match='expected --param NAME=VALUE'):
        acquisition_params(p.parse_args(['--param', 'fps']))
    assert is_loopback('127.0.0.1') and is_loopback('::1') and is_loopback('localhost')
    assert not is_loopback('0.0.0.0') and not is_loopback('192.168.1.5')
