"""Horizontal bands: the refinement of one frame split over threads
(``MatcherConfig.threads``), each band with an overlap (halo) so that the result does not
depend on the number of threads."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

from stereofas_ros.depth.config import MatcherConfig


def half_rows(rows: slice, level: int = 1) -> slice:
    """The rows of pyramid level ``level`` (pyrDown's grid) under full-resolution rows."""
    f = 1 << level
    return slice(rows.start // f, (rows.stop + f - 1) // f)


def band_halo(config: MatcherConfig, level: int = 1) -> int:
    """Rows of overlap between bands: the vertical reach of the refinement's filters."""
    return (2 * config.block_size + 20) * level


def split_bands(height: int, n: int, halo: int, align: int = 2) -> list[tuple[slice, slice]]:
    """Split rows into n bands: (computed rows with halo, rows kept), starts multiples of
    ``align``."""
    if n <= 1:
        return [(slice(0, height), slice(0, height))]
    edges = [int(round(i * height / n / align)) * align for i in range(n + 1)]
    edges[-1] = height
    out = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        lo = max(0, (a - halo) // align * align)
        hi = min(height, b + halo)
        out.append((slice(lo, hi), slice(a, b)))
    return out


_POOLS: dict[int, ThreadPoolExecutor] = {}


def thread_pool(n: int) -> ThreadPoolExecutor:
    """A shared pool of ``n`` worker threads (made on first use)."""
    if n not in _POOLS:
        _POOLS[n] = ThreadPoolExecutor(max_workers=n, thread_name_prefix='stereofas-depth')
    return _POOLS[n]
