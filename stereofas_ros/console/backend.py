"""What the web side needs from the ROS graph (``ros.console_bridge.ConsoleBridge`` is the
real one; tests may give a fake). Calls that talk to the graph block: the app runs them in
worker threads."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

from stereofas_ros.session import SessionMetadata


class ConsoleBackend(Protocol):
    def latest_images(self) -> Mapping[str, tuple[int, bytes]]:
        """Topic (relative to the camera namespace) -> (sequence, newest serialized Image)."""
        ...

    def latest_statuses(self) -> Mapping[str, tuple[Mapping[str, Any], float]]:
        """Status name -> (status as name / level / message / values, monotonic receive
        time)."""
        ...

    def recorder(self) -> str | None:
        """The node offering recorder/start, or None when there is none."""
        ...

    def output_dir(self) -> str | None:
        """The recorder's output_dir parameter (absolute), when known."""
        ...

    def start_session(self, metadata: SessionMetadata) -> tuple[bool, str]:
        """Set the recorder's metadata parameters, then call recorder/start."""
        ...

    def stop_session(self) -> tuple[bool, str]:
        ...
