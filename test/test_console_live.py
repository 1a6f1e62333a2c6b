"""The console against a real acquisition node over DDS (synthetic camera, a child process):
it finds the recorder, shows its views and /diagnostics, records a protocol step whose
session.yaml has the step's metadata, and a viewer that never keeps up costs the acquisition
nothing. Then the page in Debian's Chromium, headless (skipped without it)."""

from __future__ import annotations

import asyncio
import os
import shutil
import time
from pathlib import Path

import pytest
import yaml
from conftest import Spinner, wait_until
from console_helpers import ServerThread, http_json

from stereofas_ros.console import Console, parse_protocol
from stereofas_ros.ros.launch import NodeProcess

FPS = 5.0
PARAMS = {'fps': FPS, 'synthetic.loop_frames': 8, 'synthetic.motion': True}
PROTOCOL = {'name': 'test campaign', 'required': ['operator'], 'steps': [
    {'attack_type': 'live', 'lighting': 'office', 'distance_m': 0.5, 'duration_s': 1.5},
    {'attack_type': 'print', 'pai_id': 'print-01', 'lighting': 'lab', 'distance_m': 0.4,
     'duration_s': 1.5},
]}
CHROMIUM = shutil.which('chromium') or shutil.which('chromium-browser')


@pytest.fixture(scope='module')
def live(tmp_path_factory):
    import rclpy

    from stereofas_ros.ros.console_bridge import ConsoleBridge

    out = tmp_path_factory.mktemp('console')
    proc = NodeProcess('acquisition', {**PARAMS, 'output_dir': str(out / 'sessions')},
                       log=out / 'acquisition.log')
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    spin = Spinner(ctx).start()
    bridge = ConsoleBridge(context=ctx)
    spin.add(bridge)
    console = Console(bridge, parse_protocol(PROTOCOL), fps=FPS)
    server = ServerThread(console)
    try:
        assert wait_until(lambda: bridge.recorder(fresh=True) is not None, 60.0), \
            (out / 'acquisition.log').read_text()
        yield {'url': server.url, 'console': console, 'bridge': bridge, 'out': out,
               'proc': proc}
    finally:
        server.close()
        spin.stop()
        bridge.destroy_node()
        rclpy.shutdown(context=ctx)
        proc.stop()


def test_it_finds_the_recorder_its_views_and_status(live):
    code, state = http_json(live['url'] + '/api/state')
    assert code == 200 and state['recorder'] == '/camera/acquisition'
    # asked of the recorder without blocking the page: known after its answer
    assert wait_until(lambda: http_json(live['url'] + '/api/state')[1]['output_dir']
                      == str((live['out'] / 'sessions').resolve()), 10.0)
    assert wait_until(lambda: len(live['bridge'].latest_images()) == 5, 30.0)
    assert wait_until(lambda: any(r['name'] == 'acquisition: rgb/image_raw' for r in
                                  http_json(live['url'] + '/api/state')[1]['status']), 10.0)
    import urllib.request

    for view in ('rgb', 'ir', 'depth', 'overlay'):
        with urllib.request.urlopen(f'{live["url"]}/api/frame/{view}.jpg', timeout=20) as r:
            assert r.headers['Content-Type'] == 'image/jpeg'
            assert r.read(3) == b'\xff\xd8\xff'


def test_a_protocol_step_records_a_session_with_its_metadata(live):
    url = live['url']
    form = {'subject_id': 'sub-07', 'operator': 'ann', 'notes': 'console test'}
    code, body = http_json(url + '/api/start', {'form': {'subject_id': 'sub-07'}, 'step': 1})
    assert code == 400 and 'incomplete: expected operator' in body['error']
    code, body = http_json(url + '/api/start', {'form': form, 'step': 1})
    assert code == 200, body
    folder = Path(body['folder'])
    assert wait_until(lambda: http_json(url + '/api/state')[1]['last'] is not None, 30.0)
    last = http_json(url + '/api/state?subject_id=sub-07')[1]
    assert [s['done'] for s in last['protocol']['steps']] == [False, True]
    result = last['last']
    assert result['name'] == folder.name and result['ok']
    assert result['topics']['/camera/rgb/image_raw']['count'] >= 1
    assert result['messages'] == sum(t['count'] for t in result['topics'].values())
    doc = yaml.safe_load((folder / 'session.yaml').read_text())
    assert doc['metadata'] == {'subject_id': 'sub-07', 'attack_type': 'print',
                               'pai_id': 'print-01', 'lighting': 'lab', 'distance_m': 0.4,
                               'operator': 'ann', 'notes': 'console test'}
    import urllib.request

    with urllib.request.urlopen(url + result['preview'], timeout=60) as r:
        assert r.read(8) == b'\x89PNG\r\n\x1a\n'
    names = [s['name'] for s in http_json(url + '/api/sessions')[1]['sessions']]
    assert folder.name in names


def test_a_viewer_that_never_keeps_up_costs_the_acquisition_nothing(live):
    """A page that never acks beside one that does: the fast one gets frames at the view
    rate, and the acquisition's own /diagnostics show it kept its rate (the figures with
    and without the console: bench/bench_console.py)."""
    import aiohttp

    async def watch() -> int:
        frames = 0
        async with aiohttp.ClientSession() as s:
            async with s.ws_connect(live['url'] + '/ws') as slow, \
                    s.ws_connect(live['url'] + '/ws') as fast:
                t0 = time.monotonic()
                while time.monotonic() - t0 < 2.5:
                    msg = await fast.receive(timeout=5)
                    if msg.type == aiohttp.WSMsgType.BINARY:
                        frames += 1
                        await fast.send_str('{"ack": 1}')
                assert not slow.closed
        return frames

    frames = asyncio.run(watch())
    assert frames >= 4 * 2  # 4 views, at least 1 Hz each of the 5 Hz camera
    rows = {r['name']: r for r in http_json(live['url'] + '/api/state')[1]['status']}
    rgb = rows['acquisition: rgb/image_raw']
    assert float(rgb['rate_hz']) >= 0.8 * FPS, rgb


@pytest.mark.skipif(CHROMIUM is None, reason='no chromium on this machine (apt-get install'
                    ' chromium)')
def test_the_page_in_a_headless_browser(live, tmp_path):
    sync_api = pytest.importorskip('playwright.sync_api', reason='playwright not installed')
    shots = Path(os.environ.get('STEREOFAS_SCREENSHOTS', tmp_path))
    shots.mkdir(parents=True, exist_ok=True)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=['--no-sandbox'])
        try:
            page = browser.new_page(viewport={'width': 1400, 'height': 1100})
            page.goto(live['url'] + '/')
            page.wait_for_function("Number(document.querySelector('#view-overlay')"
                                   ".dataset.frames) >= 2", timeout=30000)
            first = page.locator('#view-rgb').screenshot()
            frames = int(page.locator('#view-rgb').get_attribute('data-frames'))
            page.wait_for_function("Number(document.querySelector('#view-rgb').dataset.frames)"
                                   f" >= {frames + 2}", timeout=30000)
            assert page.locator('#view-rgb').screenshot() != first  # the live view moves
            page.wait_for_function("/distance: 0\\.\\d\\d m/.test("
                                   "document.querySelector('#hintline').textContent)",
                                   timeout=10000)  # the hints: the face at ~0.5 m
            page.fill('input[name=subject_id]', 'bad/../id')
            err = page.locator('.err[data-for=subject_id]')
            err.filter(has_text='A-Z a-z 0-9').wait_for(timeout=10000)
            page.fill('input[name=subject_id]', 'sub-08')
            page.fill('input[name=operator]', 'bob')
            page.wait_for_function("document.querySelector('.err[data-for=subject_id]')"
                                   ".textContent === ''", timeout=10000)
            page.locator('#steps button[data-step="0"]').click()
            page.locator('#recbadge.rec').wait_for(timeout=20000)
            page.screenshot(path=str(shots / 'console_recording.png'))
            page.locator('#resulttext').filter(has_text='messages').wait_for(timeout=30000)
            page.locator('#steps li.done').first.wait_for(timeout=10000)
            text = page.locator('#resulttext').inner_text()
            assert 'messages' in text and 'sub-08' in text
            if 'STEREOFAS_SCREENSHOTS' in os.environ:  # for the README, with the preview
                page.wait_for_function("document.querySelector('#resultpreview')"
                                       ".naturalWidth > 0", timeout=60000)
            page.screenshot(path=str(shots / 'console.png'), full_page=True)
        finally:
            browser.close()
    session = [s for s in http_json(live['url'] + '/api/sessions')[1]['sessions']
               if s['metadata']['subject_id'] == 'sub-08']
    assert session and session[0]['metadata']['attack_type'] == 'live'
    assert session[0]['metadata']['operator'] == 'bob'


def _children(pid: int) -> set[int]:
    out: set[int] = set()
    for task in Path(f'/proc/{pid}/task').iterdir():
        out |= {int(c) for c in (task / 'children').read_text().split()}
    return out


def test_the_console_starts_an_acquisition_when_none_runs_and_stops_it(tmp_path):
    """`console` on a graph without a recorder (its own ROS domain): it starts the
    acquisition as its child, attaches to it, and Ctrl-C stops both."""
    import signal
    import socket
    import subprocess
    import sys

    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    env = {**os.environ, 'ROS_DOMAIN_ID': str(int(os.environ['ROS_DOMAIN_ID']) % 100 + 101)}
    proc = subprocess.Popen([sys.executable, '-m', 'stereofas_ros.nodes.console', '--port',
                             str(port), '--output-dir', str(tmp_path / 'sessions'), '--fps',
                             '2', '--param', 'synthetic.loop_frames=4', '--param', 'fps=5'],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        url = f'http://127.0.0.1:{port}'

        def attached() -> bool:
            try:
                return http_json(url + '/api/state')[1]['output_dir'] == str(
                    (tmp_path / 'sessions').resolve())
            except OSError:
                return False

        assert wait_until(attached, 90.0, interval=0.5)
        children = _children(proc.pid)
        assert len(children) == 1
        child = children.pop()
        cmdline = Path(f'/proc/{child}/cmdline').read_text()
        assert 'stereofas_ros.nodes.acquisition' in cmdline
        assert 'synthetic.loop_frames:=4' in cmdline and 'fps:=5' in cmdline
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
        assert 'starting the acquisition on the synthetic camera' in out
        assert f'open http://127.0.0.1:{port}/' in out
        assert not Path(f'/proc/{child}').exists()  # stopped (and reaped) with the console
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
