"""The console's HTTP side (aiohttp): the page and its static files, the live views over a
WebSocket, and the session actions as JSON.

Routes (all under the token when one is set: ``?token=`` once, then a cookie):
``GET /`` the page; ``GET /api/state`` recorder, recording, countdown, last result, status
rows, hints, protocol walk; ``POST /api/validate`` and ``POST /api/start`` with
``{"form": {...}, "step": N | null, "duration_s": S | null}``; ``POST /api/stop``;
``GET /api/sessions``; ``GET /api/sessions/{name}/preview.png``; ``GET /api/frame/{view}.jpg``;
``GET /ws`` the views (binary: one byte view index, then the JPEG) and the state (text,
JSON) pushed twice a second; the page acks every frame it has shown (``{"ack": 1}``) and
gets at most MAX_IN_FLIGHT frames ahead of its acks: a slow page skips frames (only the
newest is sent next) instead of queueing stale ones.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import time
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from stereofas_ros.console.form import check_form, form_schema
from stereofas_ros.console.sessions import session_folder_in
from stereofas_ros.console.state import Console
from stereofas_ros.console.views import VIEWS
from stereofas_ros.errors import StereofasError

STATE_PERIOD_S = 0.5
MAX_IN_FLIGHT = len(VIEWS)  # frames sent to a page and not yet acked (shown)
VIEW_NAMES = tuple(VIEWS)
COOKIE = 'stereofas_console'


# ----------------------------------------------------------------------------- the routes

def _static(name: str) -> bytes:
    return resources.files('stereofas_ros.console').joinpath('static', name).read_bytes()


STATIC_TYPES = {'.html': 'text/html', '.js': 'text/javascript', '.css': 'text/css'}


def make_app(console: Console, token: str | None = None) -> web.Application:
    """The aiohttp application; ``token``: required on every request (not on loopback)."""

    @web.middleware
    async def check_token(request: web.Request, handler: Any) -> web.StreamResponse:
        if token is None:
            return await handler(request)
        given = request.query.get('token') or request.cookies.get(COOKIE, '')
        if not hmac.compare_digest(given.encode(), token.encode()):
            raise web.HTTPForbidden(text='expected the console token (?token=... in the URL'
                                    ' the console printed)')
        response = await handler(request)
        if 'token' in request.query and not response.prepared:
            response.set_cookie(COOKIE, token, httponly=True, samesite='Strict')
        return response

    app = web.Application(middlewares=[check_token], client_max_size=64 * 1024)

    async def index(_req: web.Request) -> web.Response:
        return web.Response(body=_static('index.html'), content_type='text/html',
                            headers={'Cache-Control': 'no-store'})

    async def static(req: web.Request) -> web.Response:
        name = req.match_info['name']
        kind = STATIC_TYPES.get(Path(name).suffix)
        if kind is None or '/' in name:
            raise web.HTTPNotFound()
        try:
            return web.Response(body=_static(name), content_type=kind)
        except FileNotFoundError:
            raise web.HTTPNotFound() from None

    async def body_of(req: web.Request) -> dict[str, Any]:
        try:
            body = await req.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise web.HTTPBadRequest(text='expected a JSON body') from None
        if not isinstance(body, dict):
            raise web.HTTPBadRequest(text='expected a JSON object')
        return body

    async def state(req: web.Request) -> web.Response:
        return web.json_response(console.state(req.query.get('subject_id')))

    async def form(_req: web.Request) -> web.Response:
        return web.json_response(form_schema())

    async def validate(req: web.Request) -> web.Response:
        body = await body_of(req)
        result = check_form(body.get('form') or {})
        return web.json_response({'ok': result.ok, 'errors': result.errors})

    async def start(req: web.Request) -> web.Response:
        code, body = await console.start(await body_of(req))
        return web.json_response(body, status=code)

    async def stop(_req: web.Request) -> web.Response:
        code, body = await console.stop()
        return web.json_response(body, status=code)

    async def sessions(_req: web.Request) -> web.Response:
        out = console.output_dir()
        return web.json_response({'output_dir': out,
                                  'sessions': console.index.sessions(out) if out else []})

    async def preview(req: web.Request) -> web.Response:
        out = console.output_dir()
        try:
            if out is None:
                raise StereofasError('the recorder output_dir is not known yet')
            folder = session_folder_in(out, req.match_info['name'])
            png = await asyncio.to_thread(console.previews.png, folder)
        except StereofasError as exc:
            raise web.HTTPNotFound(text=str(exc)) from None
        return web.Response(body=png, content_type='image/png',
                            headers={'Cache-Control': 'no-store'})

    async def frame(req: web.Request) -> web.Response:
        view = req.match_info['view']
        if view not in VIEWS:
            raise web.HTTPNotFound(text=f'expected a view of {list(VIEWS)}')
        console.live.watchers += 1
        try:
            got = await console.live.wait_newer({}, timeout=5.0)
        finally:
            console.live.watchers -= 1
        if view not in got:
            raise web.HTTPServiceUnavailable(text=f'no {view} image yet')
        return web.Response(body=got[view][1], content_type='image/jpeg',
                            headers={'Cache-Control': 'no-store'})

    async def ws(req: web.Request) -> web.WebSocketResponse:
        sock = web.WebSocketResponse(heartbeat=20.0)
        await sock.prepare(req)
        subject: list[str | None] = [None]
        in_flight = [0]
        acked = asyncio.Event()

        async def receive() -> None:
            # the page says whose protocol walk it wants, and acks each frame it has shown
            async for msg in sock:
                if msg.type != WSMsgType.TEXT:
                    continue
                with contextlib.suppress(ValueError, AttributeError, TypeError):
                    data = json.loads(msg.data)
                    if 'ack' in data:
                        in_flight[0] = max(0, in_flight[0] - int(data['ack']))
                        acked.set()
                    if 'subject_id' in data:
                        subject[0] = str(data['subject_id'])

        reader = asyncio.create_task(receive())
        console.live.watchers += 1
        seen: dict[str, int] = {}
        console.live.viewers.append(seen)
        next_state = 0.0
        try:
            while not sock.closed:
                now = time.monotonic()
                if now >= next_state:
                    next_state = now + STATE_PERIOD_S
                    await sock.send_str(json.dumps(console.state(subject[0])))
                if in_flight[0] >= MAX_IN_FLIGHT:  # a slow page: wait, newer frames replace
                    acked.clear()               # the ones it has not got yet
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(acked.wait(), STATE_PERIOD_S)
                    continue
                newer = await console.live.wait_newer(seen, timeout=STATE_PERIOD_S)
                for view, (version, jpeg) in newer.items():
                    await sock.send_bytes(bytes([VIEW_NAMES.index(view)]) + jpeg)
                    console.live.count_sent(seen.get(view, 0), version)
                    seen[view] = version
                    in_flight[0] += 1
        except (ConnectionResetError, RuntimeError):
            pass
        finally:
            console.live.watchers -= 1
            console.live.viewers.remove(seen)
            reader.cancel()
        return sock

    async def background(app_: web.Application) -> Any:
        task = asyncio.create_task(console.live.run())
        yield
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

    app.router.add_get('/', index)
    app.router.add_get('/static/{name}', static)
    app.router.add_get('/api/state', state)
    app.router.add_get('/api/form', form)
    app.router.add_post('/api/validate', validate)
    app.router.add_post('/api/start', start)
    app.router.add_post('/api/stop', stop)
    app.router.add_get('/api/sessions', sessions)
    app.router.add_get('/api/sessions/{name}/preview.png', preview)
    app.router.add_get('/api/frame/{view}.jpg', frame)
    app.router.add_get('/ws', ws)
    app.cleanup_ctx.append(background)
    return app
