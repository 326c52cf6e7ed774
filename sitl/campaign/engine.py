"""Where the runs fly: serially, on local worker processes, or on a Dask cluster.

All three take the same run specs (built here, in the parent, from (seed, index)) and hand
back :class:`~sitl.campaign.flight.RunResult` as each run finishes; the table sorts them at
the end. A run depends only on its spec, so the engines give the same table.

- ``serial`` — in this process (``--workers 1``; tests, debugging).
- ``local`` — :class:`concurrent.futures.ProcessPoolExecutor` with ``spawn`` workers: the
  embedded default, no setup, starts in well under a second (``--workers N``, default: the
  number of CPUs).
- ``dask`` — :mod:`distributed` (``--scheduler tcp://HOST:8786``): beyond one machine. The run
  specs are self-contained (the base config and the mission travel in them), so workers need
  the hexlink package but not the spec's files.

At most a few runs per worker are in flight at once, so a million-run campaign does not
build a million futures.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from functools import partial

from sitl.campaign.flight import RunResult, fly
from sitl.campaign.sampling import RunSpec

IN_FLIGHT_PER_WORKER = 2
#: how long a campaign waits for the first Dask worker (s)
WORKER_WAIT_S = 60.0


class EngineError(RuntimeError):
    """The engine cannot run the campaign (scheduler unreachable, no workers)."""


def fly_with(run: RunSpec, runner: str | None = None) -> RunResult:
    """:func:`fly` with an explicit runner (a module-level function: picklable)."""
    return fly(run, runner=runner)


def run_serial(runs: Iterable[RunSpec], runner: str | None = None) -> Iterator[RunResult]:
    for run in runs:
        yield fly_with(run, runner)


def run_local(runs: Iterable[RunSpec], workers: int, runner: str | None = None) -> Iterator[RunResult]:
    ctx = multiprocessing.get_context("spawn")
    fn = partial(fly_with, runner=runner)
    it = iter(runs)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    pending = set()
    try:
        for run in it:
            pending.add(pool.submit(fn, run))
            if len(pending) >= workers * IN_FLIGHT_PER_WORKER:
                break
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(pool.submit(fn, nxt))
                yield f.result()
    except BaseException:
        # interrupted (Ctrl-C, SIGTERM, the consumer stopped): the finished runs are in the
        # table already; stop the runs in flight instead of waiting for them
        procs = list(getattr(pool, "_processes", {}).values())  # no public API before 3.14
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        for p in procs:
            p.join(5)
        raise
    else:
        pool.shutdown(wait=True)


def run_dask(runs: Iterable[RunSpec], client, runner: str | None = None) -> Iterator[RunResult]:
    """Runs on a Dask ``distributed.Client`` (its scheduler places them on the workers)."""
    from distributed import as_completed

    n = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
    it = iter(runs)
    first = []
    for run in it:
        first.append(client.submit(fly_with, run, runner, pure=False))
        if len(first) >= n * IN_FLIGHT_PER_WORKER:
            break
    ac = as_completed(first)
    try:
        for fut in ac:
            nxt = next(it, None)
            if nxt is not None:
                ac.add(client.submit(fly_with, nxt, runner, pure=False))
            res = fut.result()
            fut.release()
            yield res
    except BaseException:
        for f in list(ac.futures):
            f.cancel()
        raise


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def results(
    runs: Iterable[RunSpec],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    runner: str | None = None,
) -> tuple[str, Callable[[], Iterator[RunResult]], Callable[[], None]]:
    """Pick the engine: (description, start() → iterator of results, close())."""
    if client is not None or scheduler is not None:
        own = client is None
        if own:
            try:
                from distributed import Client
            except ImportError:
                raise EngineError("--scheduler needs Dask distributed: pip install 'hexlink[campaign]'") from None

            try:
                client = Client(scheduler, timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise EngineError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        from distributed.exceptions import WorkerStartTimeoutError

        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (WorkerStartTimeoutError, TimeoutError, OSError):
            address = scheduler or getattr(client.scheduler, "address", "?")
            if own:
                client.close()
            raise EngineError(
                f"no Dask worker joined the scheduler {address} within "
                f"{WORKER_WAIT_S:g} s (start one: dask worker {address})"
            ) from None
        n = len(client.scheduler_info()["workers"])
        return (
            f"dask {client.scheduler.address} ({n} workers)",
            lambda: run_dask(runs, client, runner),
            (client.close if own else (lambda: None)),
        )
    workers = default_workers() if workers is None else workers
    if workers <= 1:
        return "serial (this process)", lambda: run_serial(runs, runner), lambda: None
    return f"local pool ({workers} worker processes)", lambda: run_local(runs, workers, runner), lambda: None
