"""The console's state, apart from HTTP: the recording under way (folder, start, duration,
protocol step) and its countdown, the last result (counts, drops, preview), the protocol
walk, and the start / stop actions through the backend."""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stereofas_ros.console.backend import ConsoleBackend
from stereofas_ros.console.form import check_form
from stereofas_ros.console.live import LiveViews
from stereofas_ros.console.previews import PreviewCache
from stereofas_ros.console.protocol import Protocol
from stereofas_ros.console.sessions import SessionIndex, finished_metadata, session_record
from stereofas_ros.console.status import status_rows
from stereofas_ros.errors import StereofasError


@dataclass
class Recording:
    folder: Path
    started: float  # monotonic
    duration_s: float | None
    step: int | None


class Console:
    """The page's state: the recording under way, the last result, the protocol."""

    def __init__(self, backend: ConsoleBackend, protocol: Protocol | None = None,
                 fps: float = 5.0, preview_dir: Path | None = None) -> None:
        self.backend = backend
        self.protocol = protocol
        self.live = LiveViews(backend.latest_images, fps)
        self.previews = PreviewCache(preview_dir)
        self.index = SessionIndex()
        self.recording: Recording | None = None
        self.last: dict[str, Any] | None = None
        self.subject_id = ''
        self._timer: asyncio.Task[Any] | None = None
        self._lock = asyncio.Lock()

    # -- actions ---------------------------------------------------------------------------

    async def start(self, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        form = body.get('form') or {}
        step, duration = body.get('step'), body.get('duration_s')
        if not isinstance(form, dict):
            return 400, {'error': 'expected form as a mapping'}
        self.subject_id = str(form.get('subject_id', ''))
        if step is not None:
            if self.protocol is None:
                return 400, {'error': 'no protocol loaded (--protocol FILE)'}
            try:
                md = self.protocol.step_metadata(int(step), form)
            except (StereofasError, ValueError) as exc:
                return 400, {'error': str(exc)}
            duration = self.protocol.steps[int(step)].duration_s
        else:
            result = check_form(form)
            if result.metadata is None:
                return 400, {'error': 'the form has errors', 'errors': result.errors}
            md = result.metadata
        if duration is not None and (not isinstance(duration, (int, float))
                                     or isinstance(duration, bool) or duration <= 0):
            return 400, {'error': f'expected duration_s > 0 or none, got {duration!r}'}
        async with self._lock:
            if self.recording is not None:
                return 409, {'error': f'already recording into {self.recording.folder}'}
            ok, msg = await asyncio.to_thread(self.backend.start_session, md)
            if not ok:
                return 409, {'error': msg}
            folder = Path(msg.rsplit(' ', 1)[-1])
            self.recording = Recording(folder, time.monotonic(),
                                       None if duration is None else float(duration),
                                       None if step is None else int(step))
            self.last = None
            if duration is not None:
                self._timer = asyncio.create_task(self._stop_after(float(duration)))
        return 200, {'message': msg, 'folder': str(folder)}

    async def _stop_after(self, seconds: float) -> None:
        await asyncio.sleep(seconds)
        await self.stop(from_timer=True)

    async def stop(self, from_timer: bool = False) -> tuple[int, dict[str, Any]]:
        async with self._lock:
            if self._timer is not None and not from_timer:
                self._timer.cancel()
            self._timer = None
            rec = self.recording
            ok, msg = await asyncio.to_thread(self.backend.stop_session)
            if rec is None and not ok:
                return 409, {'error': msg}
            self.recording = None
            folder = rec.folder if rec is not None else Path(msg.split('\n')[0].rsplit(' ', 1)[-1])
            result: dict[str, Any] = {'ok': ok, 'message': msg, 'name': folder.name}
            try:
                result.update(session_record(folder))
            except StereofasError as exc:
                result['error'] = str(exc)
            result['preview'] = f'/api/sessions/{folder.name}/preview.png'
            self.last = result
        return 200, result

    # -- what the page shows ---------------------------------------------------------------

    def output_dir(self) -> str | None:
        return self.backend.output_dir()

    def protocol_walk(self, subject_id: str) -> dict[str, Any] | None:
        if self.protocol is None:
            return None
        out = self.output_dir()
        done = self.protocol.done(subject_id, finished_metadata(
            self.index.sessions(out, day='') if out else []))
        return {'name': self.protocol.name, 'required': list(self.protocol.required),
                'subject_id': subject_id,
                'steps': [{**s.to_dict(), 'done': d}
                          for s, d in zip(self.protocol.steps, done, strict=True)]}

    def state(self, subject_id: str | None = None) -> dict[str, Any]:
        rec = self.recording
        recording = None
        if rec is not None:
            elapsed = time.monotonic() - rec.started
            recording = {'folder': str(rec.folder), 'name': rec.folder.name,
                         'elapsed_s': elapsed, 'step': rec.step, 'duration_s': rec.duration_s,
                         'remaining_s': None if rec.duration_s is None
                         else max(0.0, rec.duration_s - elapsed)}
        return {'recorder': self.backend.recorder(), 'output_dir': self.output_dir(),
                'recording': recording, 'last': self.last,
                'status': status_rows(self.backend.latest_statuses()),
                'hints': self.live.hints,
                'live': {**self.live.stats.to_dict(), 'behind': self.live.behind()},
                'protocol': self.protocol_walk(subject_id if subject_id is not None
                                               else self.subject_id)}
