"""Device timestamps to host (ROS) time, without the transfer jitter and without drift.

A device stamps each capture with its own clock (microseconds since it powered up, or the
recording's time in a playback). The host time at which the frame arrives is the capture
time plus a transfer delay that varies frame to frame. The stamp is

    stamp = device / rate + offset

with ``offset`` the lower envelope of ``host - device / rate`` over the last ``window_s``
seconds: the intervals between stamps are the device's (no USB or scheduling jitter), a
stamp is never later than its frame's arrival, and since the envelope is over a sliding
window the two clocks' drift (tens of ppm) is followed instead of piling up. A device clock
that jumps (a reset, a playback that loops) re-anchors the mapping. ``rate`` is the
playback rate (device time runs ``rate`` times faster than host time).
"""

from __future__ import annotations

from collections import deque

NS = 1_000_000_000


class DeviceClock:
    """Maps device timestamps (ns) to host timestamps (ns); see the module docstring."""

    def __init__(self, rate: float = 1.0, window_s: float = 10.0,
                 max_jump_s: float = 1.0) -> None:
        if rate <= 0 or window_s <= 0 or max_jump_s <= 0:
            raise ValueError(f'expected positive rate, window and jump, got {rate},'
                             f' {window_s}, {max_jump_s}')
        self.rate = rate
        # device ns -> host ns in integers: a float division of epoch-sized nanoseconds
        # would round each stamp by up to ~100 ns, and the steps with it
        self._rate_ppb = max(1, round(rate * NS))
        self.window_ns = int(window_s * NS)
        self.max_jump_ns = int(max_jump_s * NS)
        # (host_ns, host - device/rate), the differences increasing: a monotonic queue whose
        # head is the minimum over the window.
        self._low: deque[tuple[int, int]] = deque()
        self._last: tuple[int, int] | None = None  # (device_ns, host_ns) of the last frame
        self._last_stamp = 0
        self.anchors = 0  # how often the mapping was (re-)anchored

    def stamp(self, device_ns: int, host_ns: int) -> int:
        """The host-time stamp of a frame with this device time that arrived at host_ns."""
        if self._last is not None:
            dev_step = (device_ns - self._last[0]) * NS // self._rate_ppb
            host_step = host_ns - self._last[1]
            if dev_step < 0 or abs(dev_step - host_step) > self.max_jump_ns:
                self._low.clear()
        if not self._low:
            self.anchors += 1
            self._last_stamp = 0
        self._last = (device_ns, host_ns)
        mapped = device_ns * NS // self._rate_ppb
        diff = host_ns - mapped
        while self._low and self._low[-1][1] >= diff:
            self._low.pop()
        self._low.append((host_ns, diff))
        while self._low[0][0] < host_ns - self.window_ns:
            self._low.popleft()
        stamp = mapped + self._low[0][1]
        # The envelope can rise when its minimum leaves the window: never step backwards.
        stamp = max(stamp, self._last_stamp + 1)
        self._last_stamp = stamp
        return stamp
