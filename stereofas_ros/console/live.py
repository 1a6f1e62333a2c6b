"""The live views at the view rate: the newest serialized images in, one JPEG per view out,
each with a version; viewers wait for a newer version and so only ever get the newest
frame (a slow viewer skips frames, counted, and holds nobody up).

The renderer decodes and encodes in a worker thread, only while somebody watches and only
when a topic has a new message; its own cost is measured (``stats``)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from stereofas_ros.console.hints import frame_hints
from stereofas_ros.console.views import VIEWS, decode_all, encode_jpeg, render_view

HINT_PERIOD_S = 1.0


@dataclass
class LiveStats:
    rendered: int = 0  # render passes that produced at least one new view
    render_ms: list[float] = field(default_factory=list)  # the newest passes' times
    sent: int = 0  # frames sent to viewers
    skipped: int = 0  # newer frames a viewer never got (it was slower than the views)

    def to_dict(self) -> dict[str, Any]:
        times = sorted(self.render_ms)
        p50 = times[len(times) // 2] if times else None
        return {'rendered': self.rendered, 'render_p50_ms': p50, 'sent': self.sent,
                'skipped': self.skipped}


class LiveViews:
    """``latest()``: topic -> (sequence number, serialized Image), the bridge's newest."""

    def __init__(self, latest: Callable[[], Mapping[str, tuple[int, bytes]]],
                 fps: float = 5.0) -> None:
        self.latest = latest
        self.period = 1.0 / fps
        self.jpegs: dict[str, tuple[int, bytes]] = {}
        self.hints: dict[str, Any] | None = None
        self.stats = LiveStats()
        self.watchers = 0
        self.viewers: list[dict[str, int]] = []  # per viewer: view -> version it last got
        self._seen: dict[str, int] = {}
        self._hints_at = 0.0
        self._changed: asyncio.Condition | None = None

    def _condition(self) -> asyncio.Condition:
        if self._changed is None:
            self._changed = asyncio.Condition()
        return self._changed

    def render_once(self, with_hints: bool) -> bool:
        """Decode the topics with a new message and redraw their views (a worker thread)."""
        t0 = time.perf_counter()
        latest = dict(self.latest())
        fresh = {t for t, (seq, _) in latest.items() if self._seen.get(t) != seq}
        if not fresh and not with_hints:
            return False
        arrays = decode_all({t: raw for t, (_, raw) in latest.items()})
        self._seen = {t: seq for t, (seq, _) in latest.items()}
        changed = False
        for view, topics in VIEWS.items():
            if not fresh.intersection(topics):
                continue
            img = render_view(view, arrays)
            if img is None:
                continue
            version = self.jpegs.get(view, (0, b''))[0] + 1
            self.jpegs[view] = (version, encode_jpeg(img))
            changed = True
        if with_hints:
            self.hints = frame_hints(arrays)
        if changed:
            self.stats.rendered += 1
            self.stats.render_ms = [*self.stats.render_ms[-99:],
                                    (time.perf_counter() - t0) * 1e3]
        return changed

    async def run(self) -> None:
        """Render at the view rate while somebody watches (the app runs it as a task)."""
        loop = asyncio.get_running_loop()
        while True:
            start = loop.time()
            if self.watchers > 0:
                hints = start - self._hints_at >= HINT_PERIOD_S
                if hints:
                    self._hints_at = start
                if await loop.run_in_executor(None, self.render_once, hints):
                    async with self._condition():
                        self._condition().notify_all()
            await asyncio.sleep(max(0.0, self.period - (loop.time() - start)))

    async def wait_newer(self, seen: Mapping[str, int], timeout: float
                         ) -> dict[str, tuple[int, bytes]]:
        """The views newer than ``seen`` (view -> version), waiting up to ``timeout`` s."""
        def newer() -> dict[str, tuple[int, bytes]]:
            return {v: j for v, j in self.jpegs.items() if j[0] > seen.get(v, 0)}

        found = newer()
        if found:
            return found
        cond = self._condition()
        async with cond:
            try:
                await asyncio.wait_for(cond.wait_for(lambda: bool(newer())), timeout)
            except TimeoutError:
                return {}
        return newer()

    def behind(self) -> list[int]:
        """Per viewer, the frames drawn since the ones it last got (a slow viewer's grows;
        it will only get the newest)."""
        return [sum(v - seen.get(name, 0) for name, (v, _) in self.jpegs.items())
                for seen in self.viewers]

    def count_sent(self, before: int, now: int) -> None:
        """A viewer got version ``now`` of a view after ``before``: the ones between it
        skipped (it was slower than the views)."""
        self.stats.sent += 1
        if before:
            self.stats.skipped += max(0, now - before - 1)
