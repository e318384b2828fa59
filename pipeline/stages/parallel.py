"""Units of work (one capture of a stage) run over local processes (``-j N``) or a dask.distributed
cluster (``--executor dask --scheduler ADDRESS``), with a progress line per chunk of units done: units
done / total, failures so far, elapsed time and the time left.

A unit is a function and its arguments, shipped to the worker with cloudpickle (the stages'
units are closures over their options); each unit writes its own files atomically and returns
a small result, so workers share nothing but the DERIVED folder (on a cluster: a shared
filesystem). Units travel in chunks (``chunks``): a task's round trip costs the worker time
whatever the task does. The settings are the command line's, set once per run (``settings``).
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from pipeline.io import timing


@dataclass
class Settings:
    jobs: int = 1              # local worker processes (1: in this process)
    client: object = None      # a dask.distributed Client, if the run goes to a cluster


SETTINGS = Settings()
# A LocalCluster shares the machine's cores with its scheduler, nannies and client. Their periodic
# work (the workers' statistical profiler every 10 ms, event-loop ticks every 20 ms, the system
# monitor, work stealing, which units of one stage never need) made a 2-core run of 24 captures
# use 16 % more CPU than the local pool; 8 % with these settings
#
# The nanny also starts its workers with MALLOC_TRIM_THRESHOLD_=65536 (its pre-spawn-environ),
# which fixes glibc's thresholds: every array over 128 kB is then a fresh mmap and its page
# faults. None of it here: the workers take this process's environment, BLAS's threads included
# (cli.limit_blas_threads)
_LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.scheduler.work-stealing": False,
    "distributed.nanny.pre-spawn-environ": {},
}


@contextlib.contextmanager
def settings(jobs: int | None = None, scheduler: str | None = None, executor: str = "local"):
    """Run the block's stages with these workers: ``jobs`` local processes (default: every
    core), or a dask.distributed scheduler's (``executor="dask"``; a scheduler address, or None
    for a LocalCluster of ``jobs`` worker processes)."""
    global SETTINGS
    old = SETTINGS
    client = cluster = None
    if executor == "dask":
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise ValueError("--executor dask needs dask.distributed: pip install 'gaitware[dask]'") from exc
        if scheduler:
            client = Client(scheduler)
        else:
            import dask
            with dask.config.set(_LOCAL_CLUSTER_CONFIG):
                cluster = LocalCluster(n_workers=jobs or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
            client = Client(cluster)
    elif executor != "local":
        raise ValueError(f"unknown executor {executor!r}; use local or dask")
    SETTINGS = Settings(jobs=jobs if jobs else (os.cpu_count() or 1), client=client)
    try:
        yield SETTINGS
    finally:
        SETTINGS = old
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _peak_mb() -> float:
    """This process's peak resident set so far, MB (Linux reports kB)."""
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


MOST_PER_CHUNK = 8


def chunks(n: int, workers: int) -> list[tuple[int, int]]:
    """[start, stop) of the chunks ``n`` units travel to ``workers`` workers in: each a quarter of
    what is left per worker, at most MOST_PER_CHUNK and at least one (guided self-scheduling:
    large chunks first, single units at the end, so no worker waits long on another's last).

    Measured on this 2-core machine with 540 units of 50 ms CPU (13.5 s of work a worker), one
    unit a task: dask's took 15.3 s, the local pool's 13.9, so each of dask's 270 tasks a worker
    idled it about 5 ms more."""
    out, i = [], 0
    while i < n:
        size = max(1, min(MOST_PER_CHUNK, (n - i) // (4 * max(workers, 1))))
        out.append((i, i + size))
        i += size
    return out


def _run(label: str, fn, args):
    """One unit, its time counted as stage ``label``'s kernel (pipeline.io.timing)."""
    with timing.stage(label), timing.part("kernel"):
        return fn(*args)


def _invoke(payload: bytes):
    """([results], peak MB, the parts they took) of one (label, [(function, args), ...]) chunk of
    units in a worker."""
    import cloudpickle
    label, units = cloudpickle.loads(payload)
    timing.take()                   # a forked worker starts with a copy of its parent's totals
    outs = [_run(label, fn, args) for fn, args in units]
    return outs, _peak_mb(), timing.take()


_OPENGL = False       # whether this process has made an OpenGL context (opengl_made)


def opengl_made() -> None:
    """Record that this process has made an OpenGL context (a MuJoCo strip rendered): a child
    forked from it inherits that state broken, and a render there hangs (measured: a report's
    pages drawn in one process, then over forked workers), so workers started after it come
    from a clean process (``run_units``)."""
    global _OPENGL
    _OPENGL = True


def run_units(label: str, units: list, failed=lambda result: False, noun: str = "captures") -> list:
    """Results of units [(function, args), ...] in their order, run with SETTINGS in ``chunks``;
    prints a progress line per chunk done (``failed(result)`` says which units count as
    failures), with the largest peak resident set of the processes that ran the units so far.
    Local workers are forked from this process, unless it has made an OpenGL context
    (``opengl_made``): then from a clean one (multiprocessing's forkserver: the caller's script
    needs an ``if __name__ == "__main__":`` guard, and each worker imports what its units use)."""
    import cloudpickle
    n, results, done, failures, t0, peak = len(units), [None] * len(units), 0, 0, time.monotonic(), 0.0

    def progress(start, out):
        nonlocal done, failures, peak
        outs, unit_peak, parts = out
        results[start:start + len(outs)] = outs
        timing.add(parts)
        done += len(outs)
        failures += sum(bool(failed(r)) for r in outs)
        peak = max(peak, unit_peak)
        el = time.monotonic() - t0
        print(f"[{label}] {done}/{n} {noun}, {failures} failed, {el:.1f}s elapsed, eta {el / done * (n - done):.0f}s, "
              f"worker peak {peak:.0f} MB", file=sys.stderr, flush=True)

    s = SETTINGS
    if s.client is None and (s.jobs <= 1 or n <= 1):
        for i, (fn, args) in enumerate(units):
            progress(i, ([_run(label, fn, args)], _peak_mb(), {}))
        return results
    if not n:
        return results
    workers = (sum(w["nthreads"] for w in s.client.scheduler_info()["workers"].values()) if s.client is not None
               else min(s.jobs, n))
    spans = chunks(n, workers)
    payloads = [cloudpickle.dumps((label, units[a:b])) for a, b in spans]
    if s.client is not None:
        from distributed import as_completed as dask_completed
        futures = s.client.map(_invoke, payloads, pure=False)
        start = {f.key: a for f, (a, _) in zip(futures, spans)}
        # results gathered as they come, not one round trip each (the scheduler shares the cores)
        for f, out in dask_completed(futures, with_results=True):
            progress(start[f.key], out)
    else:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("forkserver" if _OPENGL else "fork")) as pool:
            futures = {pool.submit(_invoke, p): a for p, (a, _) in zip(payloads, spans)}
            for f in as_completed(futures):
                progress(futures[f], f.result())
    return results
