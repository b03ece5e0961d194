"""Monte Carlo studies: many runs of a scenario, in parallel processes or on a Dask cluster.

Run ``i`` is seeded by ``SeedSequence(seed, spawn_key=(i,))`` (:mod:`mnbv_opt.sim.loop`), so the
results are identical for any number of workers or scheduler, and a study resumed from the runs it
left on disk (:mod:`mnbv_opt.sim.store`) is identical to one that was never interrupted.

Interrupts and faults: Ctrl-C (to the process or its group) stops a study within a frame in this
process, and terminates the worker processes at once (they ignore SIGINT, so no solver is cut short
mid-call); the runs finished so far are on disk when an output folder was given, and
:class:`StudyInterrupted` says how many. On a Dask cluster a lost worker's runs are retried by the
scheduler; a lost scheduler ends the study with :class:`StudyAborted` (one line), the finished runs
kept; no worker within ``worker_timeout`` seconds is an :class:`StudyAborted` too.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass

from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.planners.base import planner_class, vary
from mnbv_opt.sim import store
from mnbv_opt.sim.loop import RunResult, simulate_run
from mnbv_opt.sim.scenarios import Scenario

_RUN_LOCK = threading.Lock()  # the compiled Functions' buffers are per process, not re-entrant


@dataclass(frozen=True)
class _Task:
    """One run of a study, as sent to a worker process."""

    scenario: Scenario
    objective: str
    run: int
    seed: int
    realization: str | None
    frames: int


_BLAS: list = []


def _one_blas_thread() -> None:
    """This worker process runs one BLAS thread (once per process): the runs are the parallelism, and
    several BLAS threads per worker on the same cores oversubscribe them (the horizon planner's small
    dense products ran about ten times slower with two workers on two cores, measured)."""
    if not _BLAS:
        from threadpoolctl import threadpool_limits

        _BLAS.append(threadpool_limits(limits=1, user_api="blas"))


def _task(t: _Task, stop=None) -> RunResult:
    _one_blas_thread()
    with _RUN_LOCK:
        return simulate_run(t.scenario, t.objective, t.run, seed=t.seed, realization=t.realization, frames=t.frames,
                            stop=stop)


class StudyInterrupted(KeyboardInterrupt):
    """The study was interrupted (Ctrl-C); the message says how many runs finished and where they are."""


class StudyAborted(SolverError):
    """The study could not go on (its Dask scheduler was lost, no worker came); the message says why
    and where the finished runs are."""


@dataclass
class StudyResult:
    """Runs of one scenario: ``runs[objective]`` is the list of RunResult ordered by run index;
    ``wall_seconds[objective]`` the wall time of that objective's batch."""

    scenario: Scenario
    seed: int
    realization: str | None
    frames: int
    workers: int  # worker processes (on a Dask cluster: the workers connected when the study started)
    runs: dict
    wall_seconds: dict
    scheduler: str | None = None
    resumed: int = 0  # runs loaded from the output folder instead of computed
    planner_options: object = None  # the planner's options as run (the realization applied; objective per run)


def _progress(total, desc, enabled, initial=0):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="run", disable=not enabled, file=None, leave=True,
                dynamic_ncols=True)


def _settle(scn: Scenario, objectives, runs, seed, realization, frames) -> tuple:
    """A study's settings checked, the scenario's defaults filled in: ``(objectives, runs, seed,
    run_options, frames)``; an :class:`InputError` for a bad one (before any work)."""
    if not planner_class(scn.planner).objectives:  # a planner without objectives: one batch under its name
        if objectives is not None:
            vary(scn.planner, scn.planner_options, objectives[0] if objectives else "")  # says why not
        objectives = (scn.planner,)
    else:
        objectives = tuple(scn.objectives if objectives is None else objectives)
        for o in objectives:  # a planner that cannot plan for this objective fails here, before any work
            vary(scn.planner, scn.planner_options, o)
    if len(set(objectives)) != len(objectives):
        raise InputError(f"objectives must be distinct, got {', '.join(objectives)}")
    runs = scn.runs if runs is None else int(runs)
    if runs < 1:
        raise InputError(f"runs must be >= 1, got {runs}")
    seed = scn.seed if seed is None else int(seed)
    if seed < 0:
        raise InputError(f"seed must be >= 0, got {seed}")
    # a bad realization fails here, before any work
    run_options = vary(scn.planner, scn.planner_options, None, realization)
    frames = scn.frames if frames is None else int(frames)
    if frames < 2:
        raise InputError(f"frames must be >= 2, got {frames}")
    return objectives, runs, seed, run_options, frames


def check_workers(workers: int | None, worker_timeout: float) -> int:
    """The number of worker processes (``os.cpu_count()`` for None); an :class:`InputError` for
    fewer than one or a ``worker_timeout`` that is not positive."""
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise InputError(f"workers must be >= 1, got {workers}")
    if not worker_timeout > 0:
        raise InputError(f"worker_timeout must be positive, got {worker_timeout}")
    return workers


def study_fingerprint(scn: Scenario, objectives=None, *, runs: int | None = None, seed: int | None = None,
                      realization: str | None = None, frames: int | None = None) -> dict:
    """The fingerprint (:func:`mnbv_opt.sim.store.fingerprint`) of the study that :func:`run_study`
    runs with these arguments, the scenario's defaults filled in as it fills them."""
    objectives, runs, seed, run_options, frames = _settle(scn, objectives, runs, seed, realization, frames)
    return store.fingerprint(scn, seed=seed, frames=frames, realization=getattr(run_options, "realization", None),
                             objectives=objectives, runs=runs)


def run_study(
    scn: Scenario,
    objectives=None,
    *,
    runs: int | None = None,
    seed: int | None = None,
    workers: int | None = None,
    realization: str | None = None,
    frames: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    out_dir=None,
    resume: bool = False,
    force: bool = False,
    worker_timeout: float = 60.0,
    realize: str | None = None,
) -> StudyResult:
    """Run ``runs`` simulations of each objective, in parallel across ``workers`` processes
    (default ``os.cpu_count()``; 1 runs in this process) or on a Dask cluster (``scheduler``: the
    address of a ``dask.distributed`` scheduler, or ``"local"`` for a LocalCluster with ``workers``
    processes). The results are identical for any worker count or scheduler.

    ``out_dir``: write every finished run there as it completes (:mod:`mnbv_opt.sim.store`); the
    folder is checked (writable, not another study's) before any work. ``resume``: load the runs of
    the same study found there and compute only the missing ones; ``force``: remove a previous
    study's files first. ``worker_timeout``: seconds to wait for a Dask worker to connect.
    ``realize`` is the earlier spelling of ``realization``.

    Raises :class:`StudyInterrupted` on Ctrl-C and :class:`StudyAborted` when a Dask cluster is lost;
    :class:`~mnbv_opt.errors.InputError` for bad arguments."""
    if realize is not None:  # the keyword of earlier versions
        realization = realize if realization is None else realization
    objectives, runs, seed, run_options, frames = _settle(scn, objectives, runs, seed, realization, frames)
    realization = getattr(run_options, "realization", None)
    workers = check_workers(workers, worker_timeout)
    out = None
    if out_dir is not None:
        fp = store.fingerprint(scn, seed=seed, frames=frames, realization=realization, objectives=objectives, runs=runs)
        out = store.prepare(out_dir, fp, resume=resume, force=force)
    elif resume or force:
        raise InputError("--resume and --force need an output folder (--out)")

    results = {o: [None] * runs for o in objectives}
    resumed = 0
    if out is not None and resume:
        for o in objectives:
            for i, rr in store.finished_runs(out, o, runs).items():
                results[o][i] = rr
                resumed += 1
    todo = {o: [i for i in range(runs) if results[o][i] is None] for o in objectives}
    tasks = {o: [_Task(scn, o, i, seed, realization, frames) for i in todo[o]] for o in objectives}
    walls: dict = {}
    total = len(objectives) * runs

    def done(rr: RunResult) -> None:
        if out is not None:
            store.save_run(out, rr)
        results[rr.objective][rr.run] = rr

    def finished() -> int:
        return sum(r is not None for v in results.values() for r in v)

    def where() -> str:
        return f"; kept in {out} (continue with --resume)" if out is not None and finished() else ""

    try:
        if scheduler is not None:
            workers = _run_dask(scn, realization, tasks, workers, scheduler, progress, done, walls, worker_timeout,
                                runs, where)
        elif workers == 1 or sum(map(len, todo.values())) <= 1:
            _run_here(tasks, progress, done, walls, runs)
        else:
            _run_pool(scn, realization, tasks, workers, progress, done, walls, runs)
    except KeyboardInterrupt:
        raise StudyInterrupted(f"interrupted after {finished()} of {total} runs{where()}") from None
    return StudyResult(scn, seed, realization, frames, workers, results, walls, scheduler, resumed, run_options)


@contextlib.contextmanager
def _sigint_flag():
    """In the main thread: SIGINT sets the yielded Event instead of raising inside a (CasADi) call; the
    loop checks it every frame. Elsewhere: an Event nobody sets."""
    flag = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = signal.signal(signal.SIGINT, lambda *_: flag.set())
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_here(tasks, progress, done, walls, runs) -> None:
    with _sigint_flag() as flag:
        for o, ts in tasks.items():
            t0 = time.perf_counter()
            with _progress(runs, o, progress, runs - len(ts)) as bar:
                for t in ts:
                    done(_task(t, stop=flag))
                    bar.update(1)
                    if flag.is_set():
                        raise KeyboardInterrupt
            walls[o] = time.perf_counter() - t0


def _ignore_sigint() -> None:
    """Worker processes ignore Ctrl-C: the parent terminates them (no solver cut short mid-call); they
    run one BLAS thread each (:func:`_one_blas_thread`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _one_blas_thread()


def _run_pool(scn, realization, tasks, workers, progress, done, walls, runs) -> None:
    import multiprocessing as mp

    n = min(workers, max(map(len, tasks.values())))
    pool = mp.get_context(_start_method()).Pool(n, initializer=_ignore_sigint)
    try:
        # warm the workers (imports and compiled Functions) outside the timed batches
        pool.map(_warm, [(scn, realization)] * n, chunksize=1)
        for o, ts in tasks.items():
            t0 = time.perf_counter()
            with _progress(runs, o, progress, runs - len(ts)) as bar:
                for rr in pool.imap_unordered(_task, ts, chunksize=1):
                    done(rr)
                    bar.update(1)
            walls[o] = time.perf_counter() - t0
        pool.close()
    except BaseException:
        pool.terminate()  # pending runs are dropped, running ones killed: within milliseconds
        raise
    finally:
        pool.join()


def _start_method() -> str:
    """``fork`` on Linux (fast, and scripts need no ``if __name__ == "__main__"`` guard; the pool is
    created before any progress-bar thread), ``spawn`` elsewhere; ``MNBV_MP_START`` overrides."""
    import multiprocessing as mp
    import sys

    env = os.environ.get("MNBV_MP_START")
    if env:
        if env not in mp.get_all_start_methods():
            raise InputError(f"MNBV_MP_START={env!r} is not a start method here ({', '.join(mp.get_all_start_methods())})")
        return env
    return "fork" if sys.platform.startswith("linux") else "spawn"


def _warm(args) -> int:
    """Build (or load) the compiled Functions of this worker once, with a 2-frame run."""
    scn, realization = args
    with _RUN_LOCK:
        simulate_run(scn, scn.objectives[0], 0, realization=realization, frames=2)
    return os.getpid()


@contextlib.contextmanager
def _quiet_distributed():
    """distributed's loggers print tracebacks of lost connections; the study reports one line instead."""
    names = ("distributed", "distributed.client", "distributed.worker", "distributed.nanny", "distributed.scheduler",
             "distributed.core", "distributed.comm", "tornado")
    loggers = [logging.getLogger(n) for n in names]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        for lg, lev in zip(loggers, levels, strict=True):
            lg.setLevel(lev)


def _check_address(scheduler: str) -> None:
    """A malformed scheduler address is bad input (exit 2), found before connecting."""
    from distributed.comm import parse_address, parse_host_port

    try:
        protocol, loc = parse_address(scheduler)
        if protocol not in ("tcp", "tls", "inproc", "ws", "wss", "ucx"):
            raise ValueError(f"unknown protocol {protocol!r}")
        if protocol in ("tcp", "tls", "ws", "wss"):
            parse_host_port(loc)
    except (ValueError, TypeError) as e:
        raise InputError(f"--scheduler {scheduler!r} is not a scheduler address (e.g. tcp://host:8786): {e}") from None


def _run_dask(scn, realization, tasks, workers, scheduler, progress, done, walls, worker_timeout, runs, where) -> int:
    try:
        import distributed
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError(
            "--scheduler needs dask.distributed: pip install 'dask[distributed]' (or the mnbv-opt[dask] extra)"
        ) from None
    if scheduler != "local":
        _check_address(scheduler)
    lost = (OSError, TimeoutError, distributed.CancelledError, distributed.TimeoutError,
            distributed.comm.CommClosedError)
    with _quiet_distributed():
        cluster = None
        if scheduler == "local":
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout="20s")
            except lost as e:
                raise StudyAborted(f"cannot connect to the Dask scheduler at {scheduler}: {_one_line(e)}") from None
        try:
            try:
                _wait_for_workers(client, worker_timeout, progress, scheduler)
                n_workers = len(client.nthreads())
                client.run(_warm, (scn, realization))  # build the compiled Functions on every worker once
                for o, ts in tasks.items():
                    t0 = time.perf_counter()
                    futs = client.map(_task, ts, pure=False)
                    with _progress(runs, o, progress, runs - len(ts)) as bar:
                        for f in as_completed(futs):
                            done(f.result())
                            bar.update(1)
                    walls[o] = time.perf_counter() - t0
            except lost as e:
                raise StudyAborted(f"lost the Dask scheduler at {scheduler} ({_one_line(e)}){where()}") from None
            except KeyboardInterrupt:
                raise
        finally:
            with contextlib.suppress(Exception):
                client.close(timeout=2)
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close(timeout=5)
    return n_workers


def _wait_for_workers(client, timeout: float, progress: bool, scheduler: str) -> None:
    """Wait up to ``timeout`` s for a first worker, with a progress bar that says so."""
    import distributed
    from tqdm import tqdm

    if client.nthreads():
        return
    t_end = time.monotonic() + timeout
    with tqdm(total=None, desc=f"waiting for a Dask worker at {scheduler}", bar_format="{desc}: {elapsed}",
              disable=not progress) as bar:
        while True:
            try:
                client.wait_for_workers(1, timeout=0.5)
                return
            except (TimeoutError, distributed.TimeoutError):
                pass
            if time.monotonic() > t_end:
                raise StudyAborted(f"no Dask worker connected to {scheduler} within {timeout:g} s "
                                   f"(start one with: dask worker {scheduler})") from None
            bar.refresh()


def _one_line(e: BaseException) -> str:
    s = " ".join(str(e).split())
    return s or type(e).__name__


__all__ = ["run_study", "study_fingerprint", "check_workers", "StudyResult", "StudyInterrupted", "StudyAborted"]
