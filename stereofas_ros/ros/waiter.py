"""A result that one callback (thread) waits for and another delivers: a service answer, the
next synchronised frame pair."""

from __future__ import annotations

import threading
from typing import Any


class Waiter:
    """A result that another callback (thread) delivers; ``wait`` gives it or None."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.value: Any = None

    def set(self, value: Any) -> None:
        if not self._event.is_set():
            self.value = value
            self._event.set()

    def wait(self, timeout: float) -> Any:
        return self.value if self._event.wait(timeout) else None
