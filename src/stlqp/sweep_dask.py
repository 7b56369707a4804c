"""Chunks of a sweep evaluated on Dask: a local cluster or the one at a scheduler's address.

Problem solved
--------------
The client sends every [`ChunkJob`][stlqp.sweep_chunk.ChunkJob] (the spec as
content, the starts) to the cluster and hands each chunk's records to a
callback as soon as the chunk is back, in whatever order the chunks finish.
A worker lost in the middle of a chunk costs nothing but time: the scheduler
gives its tasks to another worker (Dask's ``allowed-failures``, 3 by default,
counts such losses per task), and each task's result is taken once, so no
start is duplicated or missing. A task that fails as a whole (a worker
without stlqp, a chunk that killed its worker every time) gives every one of
its starts a ``failed`` record with the message, and the callback is told,
so that the chunk is not kept for ``--resume``. Ctrl-C (``KeyboardInterrupt``)
closes the client and the local cluster and propagates; the workers of a local
cluster ignore SIGINT, so that a Ctrl-C at a terminal (sent to the whole
process group) stops the sweep once, from the client (``docs/sweeps.md``).
"""

from __future__ import annotations

import logging
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from stlqp.core.errors import SweepInputError
from stlqp.sweep_chunk import ChunkJob, SweepRecord, evaluate_chunk, failed_record

__all__ = ["run_chunks", "CONNECT_TIMEOUT"]

#: Seconds to wait for the scheduler at ``--scheduler`` before giving up.
CONNECT_TIMEOUT = 20

#: ``on_chunk(job, records, evaluated)``: ``evaluated`` is False when the task failed as a whole.
ChunkCallback = Callable[[ChunkJob, list[SweepRecord], bool], None]


@contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while the local workers start (they inherit it); the handler restored after."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: signals are not ours to change
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def _client(workers: int | None, scheduler: str | None) -> Iterator[Any]:
    """A Dask client of the cluster at ``scheduler``, or of a new local cluster of ``workers`` processes."""
    from dask.distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError, ValueError) as exc:
            raise SweepInputError(f"--scheduler {scheduler}: cannot connect: {' '.join(str(exc).split())}") from None
    else:
        with _sigint_ignored():
            cluster = LocalCluster(
                n_workers=workers or os.cpu_count() or 1,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                # no dashboard; the scheduler's HTTP server (always started) on a free loopback port, so
                # that another cluster on the default port 8787 costs no warning
                scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                # the workers' warnings and errors (a task cancelled by Ctrl-C, a retried task, a heartbeat
                # lost while the cluster shuts down after Ctrl-C) are not the user's news: a chunk that
                # fails is recorded with its message (run_chunks), and the sweep says it was interrupted
                silence_logs=logging.CRITICAL,
            )
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_chunks(
    jobs: Sequence[ChunkJob],
    on_chunk: ChunkCallback,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
) -> None:
    """Evaluate ``jobs`` on Dask, calling ``on_chunk`` as each comes back (module docstring).

    Parameters
    ----------
    jobs : sequence of ChunkJob
        The chunks to evaluate (submitted in this order).
    on_chunk : callable
        ``on_chunk(job, records, evaluated)`` once per job, in the order they finish.
    workers : int, optional
        Local cluster size (default: all cores). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:port``).

    Raises
    ------
    SweepInputError
        No scheduler answers at ``scheduler``.
    KeyboardInterrupt
        Ctrl-C, after the client (and a local cluster) is closed.
    """
    if not jobs:
        return
    from dask.distributed import as_completed

    with _client(workers, scheduler) as client:
        futures = {client.submit(evaluate_chunk, job, pure=False): job for job in jobs}
        for future in as_completed(futures):
            job = futures[future]
            try:
                records, evaluated = future.result(), True
            except Exception as exc:  # noqa: BLE001 - the chunk is recorded as failed, never dropped
                starts = [tuple(float(v) for v in x) for x in job.starts]
                records = [failed_record(job.first_index + k, x0, job.point, exc) for k, x0 in enumerate(starts)]
                evaluated = False
            on_chunk(job, records, evaluated)
