"""A fake console backend (no ROS) and the serialized images it serves, for the console
tests: frames of known content, a recorder that writes a real session.yaml."""

from __future__ import annotations

import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from stereofas_ros.offline import image_message, make_header
from stereofas_ros.session import SessionMetadata, create_session_dir, write_session_yaml

H, W = 120, 160


def images(k: int, size: tuple[int, int] = (H, W), noise: bool = False) -> dict[str, bytes]:
    """The view topics of capture ``k``: rgb grey level k, IR ramp, depth 500 mm (a 300 mm
    square in the middle), aligned rgbi and depth. ``noise``: random RGB (large JPEGs)."""
    h, w = size
    rng = np.random.default_rng(k)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8) if noise else \
        np.full((h, w, 3), (10 * k) % 256, np.uint8)
    ir = np.tile(np.linspace(0, 1000, w).astype(np.uint16), (h, 1))
    depth = np.full((h, w), 500, np.uint16)
    depth[h // 3:2 * h // 3, w // 3:2 * w // 3] = 300
    rgbi = np.dstack([rgb, (ir >> 2).astype(np.uint8)])
    hdr = make_header(k * 10**8, 'f')
    return {'rgb/image_raw': image_message(rgb, 'rgb8', hdr),
            'ir/image_raw': image_message(ir, 'mono16', hdr),
            'depth/image_raw': image_message(depth, '16UC1', hdr),
            'aligned/rgbi/image_raw': image_message(rgbi, '8UC4', hdr),
            'aligned/depth/image_raw': image_message(depth, '16UC1', hdr)}


def write_session(out: Path, md: SessionMetadata, stopped: bool = True,
                  start: datetime | None = None) -> Path:
    folder = create_session_dir(out, md, start or datetime.now(timezone.utc))
    extra: dict[str, Any] = {'started': datetime.now(timezone.utc),
                             'topics': {'/camera/rgb/image_raw': {'count': 7, 'dropped': 1}}}
    if stopped:
        extra['stopped'] = datetime.now(timezone.utc)
    write_session_yaml(folder, md, extra)
    return folder


class FakeBackend:
    """Frames advance on every ``latest_images`` call; the recorder writes session.yaml."""

    def __init__(self, out: Path, noise: bool = False, size: tuple[int, int] = (H, W)) -> None:
        self.out = out
        self.k = 0
        self.noise = noise
        self.size = size
        self.current: tuple[SessionMetadata, Path] | None = None
        self.started: list[SessionMetadata] = []
        self._cache: dict[int, dict[str, bytes]] = {}

    def latest_images(self):
        self.k += 1
        key = self.k % 4
        if key not in self._cache:
            self._cache[key] = images(self.k, self.size, self.noise)
        return {t: (self.k, raw) for t, raw in self._cache[key].items()}

    def latest_statuses(self):
        now = time.monotonic()
        return {'acquisition: rgb/image_raw': ({'name': 'acquisition: rgb/image_raw',
                                                'level': 1, 'message': 'rate low',
                                                'values': {'rate_hz': '20.0'}}, now),
                'old: ir/image_raw': ({'name': 'old: ir/image_raw', 'level': 0,
                                       'message': 'OK', 'values': {}}, now - 10)}

    def recorder(self):
        return '/camera/acquisition'

    def output_dir(self):
        return str(self.out)

    def start_session(self, metadata):
        if self.current is not None:
            return False, 'already recording'
        folder = write_session(self.out, metadata, stopped=False)
        self.current = (metadata, folder)
        self.started.append(metadata)
        return True, f'recording into {folder}'

    def stop_session(self):
        if self.current is None:
            return False, 'not recording'
        md, folder = self.current
        self.current = None
        write_session_yaml(folder, md, {'started': datetime.now(timezone.utc),
                                        'stopped': datetime.now(timezone.utc),
                                        'topics': {'/camera/rgb/image_raw':
                                                   {'count': 12, 'dropped': 2}}})
        return True, f'recorded 12 messages into {folder}'


class ServerThread:
    """The console's aiohttp app served on a random loopback port from a thread of its own
    (so that tests may block: a browser, urllib)."""

    def __init__(self, console: Any, token: str | None = None) -> None:
        import asyncio
        import threading

        from aiohttp import web

        from stereofas_ros.console import make_app

        self.loop = asyncio.new_event_loop()
        self.runner = web.AppRunner(make_app(console, token))
        ready = threading.Event()

        def serve() -> None:
            asyncio.set_event_loop(self.loop)
            self.loop.run_until_complete(self.runner.setup())
            site = web.TCPSite(self.runner, '127.0.0.1', 0)
            self.loop.run_until_complete(site.start())
            self.port = site._server.sockets[0].getsockname()[1]  # noqa: SLF001
            ready.set()
            self.loop.run_forever()

        self.thread = threading.Thread(target=serve, daemon=True)
        self.thread.start()
        assert ready.wait(10)
        self.url = f'http://127.0.0.1:{self.port}'

    def close(self) -> None:
        import asyncio

        asyncio.run_coroutine_threadsafe(self.runner.cleanup(), self.loop).result(10)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(5)


def http_json(url: str, body: Any = None) -> tuple[int, Any]:
    """GET (or POST ``body`` as JSON) and the decoded answer, error statuses included."""
    import json
    import urllib.error
    import urllib.request

    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, headers={'Content-Type': 'application/json'})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())
