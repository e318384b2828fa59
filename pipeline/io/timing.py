"""Where a run's wall time goes: seconds per stage and part (read, write, state, model, render,
catalog, kernel, ...), summed in each process and merged by the run (``gaitware all --profile``,
table ``run_profile``).

Parts nest and are exclusive: time spent in a part inside another counts for the inner part only,
so the parts of a stage add up to the time it was measured. Each thread keeps its own nesting; a
thread other than the main one that entered no stage (a helper of a part, as the catalog's
compactions) is not timed: its time is the waiting part's. It lives in ``io`` so that every
layer can time its own parts; it costs two clock readings per part.
"""
from __future__ import annotations

import functools
import threading
import time
from collections import defaultdict
from contextlib import contextmanager

_TOTALS: dict = defaultdict(float)       # (stage, part) -> seconds
_COUNTS: dict = defaultdict(int)         # (stage, part) -> times entered
_LOCAL = threading.local()               # each thread's .stack [[part, seconds of inner parts]] and .stage [names]
_LOCK = threading.Lock()                 # the totals are the threads' together


def _mine(start: bool = False) -> threading.local | None:
    """This thread's stacks (made with ``start``, and always in the main thread), or None in a
    thread that entered no stage of its own (a helper of a part that the thread it helps times
    whole, as the catalog's compaction)."""
    if not hasattr(_LOCAL, "stage"):
        if not start and threading.current_thread() is not threading.main_thread():
            return None
        _LOCAL.stage, _LOCAL.stack = ["run"], []
    return _LOCAL


@contextmanager
def stage(name: str):
    """Attribute the block's parts to stage ``name``."""
    _mine(start=True).stage.append(name)
    try:
        yield
    finally:
        _LOCAL.stage.pop()


@contextmanager
def part(name: str):
    """Count the block's wall time, less that of the parts inside it, as part ``name`` of the
    current stage."""
    mine = _mine()
    if mine is None:
        yield
        return
    frame = [name, 0.0]
    mine.stack.append(frame)
    t0 = time.perf_counter()
    try:
        yield
    finally:
        elapsed = time.perf_counter() - t0
        mine.stack.pop()
        key = (mine.stage[-1], name)
        with _LOCK:
            _TOTALS[key] += elapsed - frame[1]
            _COUNTS[key] += 1
        if mine.stack:
            mine.stack[-1][1] += elapsed


def timed(name: str):
    """Decorator: every call of the function is part ``name``."""
    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            with part(name):
                return fn(*args, **kwargs)
        return inner
    return wrap


def take() -> dict:
    """{(stage, part): (seconds, count)} measured in this process since the last take; cleared."""
    with _LOCK:
        out = {k: (_TOTALS[k], _COUNTS[k]) for k in _TOTALS}
        _TOTALS.clear()
        _COUNTS.clear()
    return out


def add(other: dict, stage_name: str | None = None) -> None:
    """Add ``other`` (another process's take) to this process's totals; ``stage_name``
    relabels its stage."""
    with _LOCK:
        for (st, p), (seconds, count) in other.items():
            key = (stage_name or st, p)
            _TOTALS[key] += seconds
            _COUNTS[key] += count
