"""Where the session tasks run: Dask distributed (a LocalCluster, or the scheduler of a
cluster the user started with ``dask scheduler`` / ``dask worker``), or this process."""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from stereofas_ros.errors import StereofasError

CONNECT_TIMEOUT_S = 20.0


@contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A ``distributed.Client``: on the scheduler at ``scheduler`` (``tcp://host:8786``),
    else on a new LocalCluster of ``workers`` single-threaded worker processes (no
    dashboard), closed on exit."""
    from distributed import Client, LocalCluster

    for name in ('distributed', 'tornado'):
        logging.getLogger(name).setLevel(logging.ERROR)
    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise StereofasError(f'expected a Dask scheduler at {scheduler}, got: {exc}'
                                 ) from None
        try:
            yield client
        finally:
            client.close()
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None, host='127.0.0.1',
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def run_tasks(func: Callable[..., Any], tasks: Sequence[tuple[Any, ...]], client: Any | None,
              on_done: Callable[[int, Any | None, BaseException | None], None]) -> None:
    """``func(*task)`` for every task, on the client's workers (None: here, in order).
    ``on_done(i, result, error)`` as each finishes, in completion order; a task that raised
    (or whose worker died) gives its error and the others go on."""
    if client is None:
        for i, task in enumerate(tasks):
            try:
                on_done(i, func(*task), None)
            except Exception as exc:  # noqa: BLE001 - reported per task, the others go on
                on_done(i, None, exc)
        return
    from distributed import as_completed

    futures = {client.submit(func, *task, pure=False): i for i, task in enumerate(tasks)}
    for fut in as_completed(list(futures)):
        i = futures[fut]
        try:
            on_done(i, fut.result(), None)
        except Exception as exc:  # noqa: BLE001 - a task's error or a lost worker
            on_done(i, None, exc)
        fut.release()
