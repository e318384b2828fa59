"""Where a run's wall time goes: seconds per stage and part (read, write, state, model, render,
catalog, kernel, ...), summed in each process and merged by the run (``gaitware all --profile``,
table ``run_profile``).

Parts nest and are exclusive: time spent in a part inside another counts for the inner part only,
so the parts of a stage add up to the time it was measured. It lives in ``io`` so that every
layer can time its own parts; it costs two clock readings per part.
"""
from __future__ import annotations

import functools
import time
from collections import defaultdict
from contextlib import contextmanager

_TOTALS: dict = defaultdict(float)       # (stage, part) -> seconds
_COUNTS: dict = defaultdict(int)         # (stage, part) -> times entered
_STACK: list = []                        # [part, seconds of inner parts]
_STAGE = ["run"]


@contextmanager
def stage(name: str):
    """Attribute the block's parts to stage ``name``."""
    _STAGE.append(name)
    try:
        yield
    finally:
        _STAGE.pop()


@contextmanager
def part(name: str):
    """Count the block's wall time, less that of the parts inside it, as part ``name`` of the
    current stage."""
    frame = [name, 0.0]
    _STACK.append(frame)
    t0 = time.perf_counter()
    try:
        yield
    finally:
        elapsed = time.perf_counter() - t0
        _STACK.pop()
        key = (_STAGE[-1], name)
        _TOTALS[key] += elapsed - frame[1]
        _COUNTS[key] += 1
        if _STACK:
            _STACK[-1][1] += elapsed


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
    out = {k: (_TOTALS[k], _COUNTS[k]) for k in _TOTALS}
    _TOTALS.clear()
    _COUNTS.clear()
    return out


def add(other: dict, stage_name: str | None = None) -> None:
    """Add ``other`` (another process's take) to this process's totals; ``stage_name``
    relabels its stage."""
    for (st, p), (seconds, count) in other.items():
        key = (stage_name or st, p)
        _TOTALS[key] += seconds
        _COUNTS[key] += count
