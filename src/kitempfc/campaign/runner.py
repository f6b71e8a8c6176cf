"""Execution of a campaign: the planned runs on the local pool or a Dask cluster, into the store.

**Plan.** :func:`plan_runs` lists the runs deterministically: for each controller (in spec
order), each condition (the Cartesian product of the grids, then the zipped lists' cases)
and each sample; ``run_id`` is the index in that list. Point ``i`` (condition and sample)
has the seed ``SeedSequence(entropy=int(spec_hash, 16), spawn_key=(i,))``; its drawn
quantities and every random component of its runs (sensor noise, turbulence, faults) come
from it. All controllers therefore fly the same draws (paired comparisons), and nothing
depends on which worker runs what, or in which order.

**Execution.** ``workers = 1`` runs in the calling process; ``workers > 1`` in a
:class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start method (CasADi
and the compiled solvers are not fork-safe once loaded); ``scheduler = "tcp://HOST:PORT"``
on a Dask distributed cluster. Before any worker starts, the parent builds every
controller once (so the compile cache ``KITEMPFC_CACHE_DIR`` holds their code and workers
only load it) and the first run's components (so a bad spec fails at once). Each worker
keeps its built controllers (:func:`~kitempfc.campaign.controllers.cached_controller`).
A run that raises is recorded with ``status = "failed"`` and the error's text; a plant
leaving Q is a crash (``status = "ok"``, ``m_crashed = 1``, the error text kept, the
closed-loop metrics NaN).
"""

from __future__ import annotations

import itertools
import multiprocessing
import signal
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

from .. import __version__
from ..errors import ConfigurationError
from .execute import RunOutcome, execute_run, prepare
from .plan import PlannedRun, plan_runs, point_seed
from .spec import CampaignSpec
from .store import CampaignStore, results_schema

__all__ = ["CampaignRun", "PlannedRun", "RunOutcome", "execute_run", "plan_runs", "point_seed", "run_campaign"]


@dataclass(frozen=True)
class CampaignRun:
    """Summary of one execution of :func:`run_campaign`."""

    directory: FsPath
    spec_hash: str
    planned: int
    already_done: int
    executed: int
    failed: int
    crashed: int
    wall_time: float


# ------------------------------------------------------------ execution
#: Seconds to wait for a Dask scheduler to answer.
CONNECT_TIMEOUT = 30.0


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles SIGINT and ends the pool


def _local(spec: CampaignSpec, runs: list[PlannedRun], workers: int) -> Iterator[RunOutcome]:
    if workers == 1:
        for r in runs:
            yield execute_run(spec, r)
        return
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init)
    try:
        pending: set[Future[RunOutcome]] = set()
        queue = iter(runs)
        for r in itertools.islice(queue, 2 * workers):
            pending.add(pool.submit(execute_run, spec, r))
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                nxt = next(queue, None)
                if nxt is not None:
                    pending.add(pool.submit(execute_run, spec, nxt))
                yield f.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _connect(address: str) -> Any:
    """A Dask client of the scheduler at ``address`` (refused in one line if there is none)."""
    try:
        from dask.distributed import Client
    except ImportError as exc:  # pragma: no cover - an extra of the package
        raise ConfigurationError(
            f"--scheduler needs dask.distributed (pip install kitempfc[campaign]): {exc}"
        ) from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigurationError(f"--scheduler {address!r}: cannot connect to a Dask scheduler: {exc}") from None


def _dask(spec: CampaignSpec, runs: list[PlannedRun], client: Any) -> Iterator[RunOutcome]:
    from dask.distributed import as_completed

    nworkers = max(1, len(client.scheduler_info().get("workers", {})))
    queue = iter(runs)
    first = [client.submit(execute_run, spec, r, pure=False) for r in itertools.islice(queue, 4 * nworkers)]
    ac = as_completed(first, loop=client.loop)
    for fut in ac:
        nxt = next(queue, None)
        if nxt is not None:
            ac.add(client.submit(execute_run, spec, nxt, pure=False))
        yield fut.result()


def run_campaign(
    spec: CampaignSpec,
    out: str | FsPath,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = False,
    flush_every: int | None = None,
    flush_seconds: float = 5.0,
    on_outcome: Callable[[RunOutcome], None] | None = None,
) -> CampaignRun:
    """Run the campaign ``spec`` into the directory ``out`` (see the module docstring).

    Parameters
    ----------
    workers : int
        Local worker processes (1: in this process), ignored with ``scheduler``.
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:PORT``).
    resume : bool
        ``out`` holds this campaign: run exactly the runs it lacks.
    progress : bool
        Show a progress bar (runs done, failed, ETA) on stderr.
    flush_every, flush_seconds
        A part is written after this many new rows (default: about 2 % of the runs,
        1 to 50) or this many seconds [s], whichever comes first, and at the end.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 1024:
        raise ConfigurationError(f"--workers must be a whole number, 1 <= N <= 1024, got {workers!r}")
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise ConfigurationError(f"--scheduler must be an address such as tcp://127.0.0.1:8786, got {scheduler!r}")
    t0 = time.perf_counter()
    planned = plan_runs(spec)
    params = [(v.name, v.is_string) for v in spec.variations]
    store = CampaignStore(out, spec.spec_hash, results_schema(params, spec.metric_columns))
    client = _connect(scheduler) if scheduler is not None else None  # before anything is written
    try:
        return _execute(
            spec, store, planned, client, workers, resume, progress, flush_every, flush_seconds, on_outcome, t0
        )
    finally:
        if client is not None:
            client.close()


def _open_store(spec: CampaignSpec, store: CampaignStore, planned: tuple[PlannedRun, ...], resume: bool) -> None:
    """Reopen the results directory of a resumed campaign, or create it with the manifest and the spec."""
    if resume:
        store.open_existing()
    else:
        store.create(
            {
                "spec_hash": spec.spec_hash,
                "name": spec.name,
                "planned_runs": len(planned),
                "version": __version__,
                "spec": spec.normalised(),
            },
            spec.source,
        )


def _progress_bar(spec: CampaignSpec, total: int, initial: int, progress: bool) -> Any:
    """The campaign's progress bar on stderr (disabled without ``progress``)."""
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=spec.name,
        unit="run",
        disable=not progress,
        file=sys.stderr,
        dynamic_ncols=True,
    )


def _execute(
    spec: CampaignSpec,
    store: CampaignStore,
    planned: tuple[PlannedRun, ...],
    client: Any,
    workers: int,
    resume: bool,
    progress: bool,
    flush_every: int | None,
    flush_seconds: float,
    on_outcome: Callable[[RunOutcome], None] | None,
    t0: float,
) -> CampaignRun:
    """The body of :func:`run_campaign` once the arguments are checked and the scheduler reached."""
    _open_store(spec, store, planned, resume)
    done = store.done_run_ids()
    missing = [r for r in planned if r.run_id not in done]
    if missing:
        prepare(spec, tuple(missing))
    every = flush_every if flush_every is not None else min(50, max(1, len(planned) // 50))
    bar = _progress_bar(spec, len(planned), len(planned) - len(missing), progress)
    buffer: list[dict[str, Any]] = []
    failed = crashed = executed = 0
    last_flush = time.monotonic()

    def flush() -> None:
        nonlocal last_flush
        store.write_part(buffer)
        buffer.clear()
        last_flush = time.monotonic()

    source = _dask(spec, missing, client) if client is not None else _local(spec, missing, workers)
    try:
        for outcome in source:
            row = outcome.row
            if outcome.series is not None:
                store.write_series(int(row["run_id"]), outcome.series)
            buffer.append(row)
            executed += 1
            failed += row["status"] == "failed"
            crashed += row.get("m_crashed") == 1.0
            if on_outcome is not None:
                on_outcome(outcome)
            bar.update(1)
            bar.set_postfix(failed=failed, crashed=crashed, refresh=False)
            if len(buffer) >= every or time.monotonic() - last_flush >= flush_seconds:
                flush()
    finally:
        # the completed runs are kept whatever ends the loop (an error, SIGINT, SIGTERM)
        if buffer:
            flush()
        bar.close()
    return CampaignRun(
        directory=store.directory,
        spec_hash=spec.spec_hash,
        planned=len(planned),
        already_done=len(planned) - len(missing),
        executed=executed,
        failed=failed,
        crashed=crashed,
        wall_time=time.perf_counter() - t0,
    )
