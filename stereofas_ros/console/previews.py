"""Session previews for the page: ``stereofas preview``'s image of a session (the first
frame with everything), drawn once per session into a cache folder of the console (the
session folder is never written to)."""

from __future__ import annotations

import tempfile
import threading
from pathlib import Path

from stereofas_ros.offline import preview_bag


class PreviewCache:
    def __init__(self, folder: Path | None = None) -> None:
        self.folder = Path(folder) if folder is not None else Path(
            tempfile.mkdtemp(prefix='stereofas_console_previews_'))
        self.folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        self._lock = threading.Lock()

    def png(self, session: Path) -> bytes:
        """The preview PNG of a session folder (StereofasError when it has no frame)."""
        out = self.folder / f'{session.name}.png'
        with self._lock:
            if not out.is_file():
                preview_bag(session / 'bag', out)
        return out.read_bytes()
