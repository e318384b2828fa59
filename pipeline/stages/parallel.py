"""Units of work (one capture of a stage) run over local processes (``-j N``) or a dask.distributed
cluster (``--executor dask --scheduler ADDRESS``), with a progress line per unit done: units
done / total, failures so far, elapsed time and the time left.

A unit is a function and its arguments, shipped to the worker with cloudpickle (the stages'
units are closures over their options); each unit writes its own files atomically and returns
a small result, so workers share nothing but the DERIVED folder (on a cluster: a shared
filesystem). The settings are the command line's, set once per run (``settings``).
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


def _invoke(payload: bytes):
    """(result, peak MB, the parts it took) of one (label, (function, args)) unit in a worker."""
    import cloudpickle
    label, (fn, args) = cloudpickle.loads(payload)
    timing.take()                   # a forked worker starts with a copy of its parent's totals
    with timing.stage(label), timing.part("kernel"):
        out = fn(*args)
    return out, _peak_mb(), timing.take()


_OPENGL = False       # whether this process has made an OpenGL context (opengl_made)


def opengl_made() -> None:
    """Record that this process has made an OpenGL context (a MuJoCo strip rendered): a child
    forked from it inherits that state broken, and a render there hangs (measured: a report's
    pages drawn in one process, then over forked workers), so workers started after it come
    from a clean process (``run_units``)."""
    global _OPENGL
    _OPENGL = True


def run_units(label: str, units: list, failed=lambda result: False, noun: str = "captures") -> list:
    """Results of units [(function, args), ...] in their order, run with SETTINGS; prints a
    progress line per unit done (``failed(result)`` says which count as failures), with the
    largest peak resident set of the processes that ran the units so far. Local workers are
    forked from this process, unless it has made an OpenGL context (``opengl_made``): then
    from a clean one (multiprocessing's forkserver: the caller's script needs an ``if __name__
    == "__main__":`` guard, and each worker imports what its units use)."""
    import cloudpickle
    n, results, done, failures, t0, peak = len(units), [None] * len(units), 0, 0, time.monotonic(), 0.0

    def progress(i, out):
        nonlocal done, failures, peak
        results[i], unit_peak, parts = out
        timing.add(parts)
        done += 1
        failures += bool(failed(results[i]))
        peak = max(peak, unit_peak)
        el = time.monotonic() - t0
        print(f"[{label}] {done}/{n} {noun}, {failures} failed, {el:.1f}s elapsed, eta {el / done * (n - done):.0f}s, "
              f"worker peak {peak:.0f} MB", file=sys.stderr, flush=True)

    s = SETTINGS
    if s.client is not None and n:
        futures = s.client.map(_invoke, [cloudpickle.dumps((label, u)) for u in units], pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        from distributed import as_completed as dask_completed
        for f in dask_completed(futures):
            progress(index[f.key], f.result())
    elif s.jobs <= 1 or n <= 1:
        for i, (fn, args) in enumerate(units):
            with timing.stage(label), timing.part("kernel"):
                out = fn(*args)
            progress(i, (out, _peak_mb(), {}))
    else:
        with ProcessPoolExecutor(min(s.jobs, n), mp_context=mp.get_context("forkserver" if _OPENGL else "fork")) as pool:
            futures = {pool.submit(_invoke, cloudpickle.dumps((label, u))): i for i, u in enumerate(units)}
            for f in as_completed(futures):
                progress(futures[f], f.result())
    return results
