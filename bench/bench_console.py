"""What the operator console costs the acquisition: the one-process acquisition records a
session without the console, then another with the console attached and its page open
(headless Chromium when there is one, else two WebSocket viewers: one that shows every frame
it gets, one that never does), and the figures are set side by side.

    python bench/bench_console.py [--seconds 20] [--fps 30] [--view-fps 5] [--rounds 2]
                                  [--out bench/results/console.json]

Figures per run: the rate and drops of every recorded stream (session.yaml), the CPU of the
acquisition and of the console (cores), and with the console the frames its viewers got.
Target (issue 15): the console costs the acquisition < 5 % of its rate and no drops.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stereofas_ros.cli.demo import demo_environment  # noqa: E402
from stereofas_ros.session import read_session_yaml  # noqa: E402

STREAMS = ('/camera/rgb/image_raw', '/camera/depth/image_raw',
           '/camera/aligned/depth/image_raw')


def streams(folder: Path) -> dict:
    _, extra = read_session_yaml(folder)
    out = {}
    for topic in STREAMS:
        rec = extra['topics'].get(topic, {})
        n, first, last = rec.get('count', 0), rec.get('first_ns'), rec.get('last_ns')
        rate = (n - 1) / ((last - first) / 1e9) if n > 1 and first and last > first else 0.0
        out[topic] = {'count': n, 'fps': round(rate, 2), 'dropped': rec.get('dropped', 0)}
    return out


def browser_cpu_s() -> float:
    """CPU seconds of every Chromium process on the machine so far."""
    from stereofas_ros.ros.probe import cpu_seconds

    total = 0.0
    for pid in (p for p in os.listdir('/proc') if p.isdigit()):
        try:
            if Path(f'/proc/{pid}/comm').read_text().strip() in ('chromium', 'chrome',
                                                                  'headless_shell'):
                total += cpu_seconds(int(pid))
        except OSError:
            continue
    return total


def wait_for_page(url: str, timeout: float) -> None:
    import urllib.request

    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url + '/api/state', timeout=5) as r:
                if r.status == 200:
                    return
        except OSError:
            if time.monotonic() > deadline:
                raise
        time.sleep(0.5)


def record(node, seconds: float, pids: dict[str, int]) -> dict:
    from stereofas_ros.ros.client import spin_for, trigger
    from stereofas_ros.ros.probe import CpuMeter

    ok, msg = trigger(node, '/camera/recorder/start', timeout=30.0)
    assert ok, msg
    cpu = CpuMeter(pids)
    cpu.start()
    spin_for(node, seconds)
    cores = cpu.stop()
    ok, msg = trigger(node, '/camera/recorder/stop', timeout=60.0)
    assert ok, msg
    folder = Path(msg.split('\n')[0].rsplit(' ', 1)[-1])
    return {'streams': streams(folder), 'cores': {n: round(c, 3) for n, c in cores.items()}}


async def websocket_viewers(url: str, seconds: float) -> dict:
    import aiohttp

    got = 0
    async with aiohttp.ClientSession() as s, s.ws_connect(url + '/ws') as _slow, \
            s.ws_connect(url + '/ws') as fast:
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            msg = await fast.receive(timeout=10)
            if msg.type == aiohttp.WSMsgType.BINARY:
                got += 1
                await fast.send_str('{"ack": 1}')
    return {'viewer': 'websocket (one acking, one never)', 'frames': got,
            'frames_per_s': round(got / seconds, 2)}


def browser_viewer(url: str, chromium: str):
    from playwright.sync_api import sync_playwright

    p = sync_playwright().start()
    browser = p.chromium.launch(executable_path=chromium, args=['--no-sandbox'])
    page = browser.new_page()
    page.goto(url + '/')

    def frames() -> int:
        return int(page.evaluate("['rgb','ir','depth','overlay'].map(v => Number("
                                 "document.querySelector('#view-' + v).dataset.frames))"
                                 ".reduce((a, b) => a + b)"))

    def close() -> None:
        browser.close()
        p.stop()
    return frames, close


def with_console(node, args, env: dict[str, str], acq, tmp: Path) -> dict:
    """Start the console attached to ``acq``, open its page, record, close both."""
    from stereofas_ros.ros.client import spin_for

    with open(tmp / 'console.log', 'ab') as log:
        console = subprocess.Popen(
            [sys.executable, '-m', 'stereofas_ros.nodes.console', '--attach-only',
             '--port', str(args.port), '--fps', str(args.view_fps)], env=env,
            stdout=log, stderr=subprocess.STDOUT)
    try:
        url = f'http://127.0.0.1:{args.port}'
        wait_for_page(url, 60.0)
        spin_for(node, 2.0)
        chromium = shutil.which('chromium')
        pids = {'acquisition': acq.proc.pid, 'console': console.pid}
        if chromium:
            frames, close = browser_viewer(url, chromium)
            spin_for(node, 3.0)
            f0, c0, t0 = frames(), browser_cpu_s(), time.monotonic()
            out = record(node, args.seconds, pids)
            out['viewer'] = {'viewer': 'headless chromium', 'frames': frames() - f0}
            out['cores']['chromium'] = round((browser_cpu_s() - c0) / (time.monotonic() - t0),
                                             3)
            close()
            return out
        import threading

        box: dict = {}
        t = threading.Thread(target=lambda: box.update(asyncio.run(
            websocket_viewers(url, args.seconds))))
        t.start()
        out = record(node, args.seconds, pids)
        t.join()
        out['viewer'] = box
        return out
    finally:
        console.send_signal(2)
        console.wait(20)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seconds', type=float, default=20.0)
    ap.add_argument('--fps', type=float, default=30.0)
    ap.add_argument('--view-fps', type=float, default=5.0)
    ap.add_argument('--rounds', type=int, default=2, help='without / with pairs')
    ap.add_argument('--port', type=int, default=18480)
    ap.add_argument('--out', type=Path)
    args = ap.parse_args()
    env = demo_environment()
    os.environ.update(env)
    import rclpy
    from rclpy.node import Node

    from stereofas_ros.ros.client import spin_for, wait_for_topics
    from stereofas_ros.ros.launch import NodeProcess

    tmp = Path(tempfile.mkdtemp(prefix='stereofas_bench_console_'))
    rclpy.init()
    node = Node('bench_console')
    acq = NodeProcess('acquisition', {'fps': args.fps, 'synthetic.loop_frames': 60,
                                      'output_dir': str(tmp / 'sessions')},
                      env=env, log=tmp / 'acquisition.log')
    result: dict = {'fps': args.fps, 'seconds': args.seconds, 'rounds': []}
    try:
        wait_for_topics(node, ['/camera/aligned/depth/image_raw'], timeout=60.0)
        spin_for(node, 3.0)
        for _ in range(args.rounds):  # interleaved: the machine's drift hits both alike
            without = record(node, args.seconds, {'acquisition': acq.proc.pid})
            result['rounds'].append({'without_console': without,
                                     'with_console': with_console(node, args, env, acq, tmp)})
    finally:
        acq.stop()
        node.destroy_node()
        rclpy.shutdown()
    result['rate_change_pct'] = {t: [round(100.0 * (r['with_console']['streams'][t]['fps']
                                                    / r['without_console']['streams'][t]['fps']
                                                    - 1.0), 1)
                                     for r in result['rounds']
                                     if r['without_console']['streams'][t]['fps']]
                                 for t in STREAMS}
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
