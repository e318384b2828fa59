"""What the benchmarks share: best-of-N timing, and OpenSim's gait2354 example in a scratch folder."""
import contextlib
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
G2354 = SHARED / "opensim-gait2354"


def times_of(fn, n: int = 5):
    """(the wall times of n runs in s (n,), the last result)."""
    times, out = np.empty(n), None
    for i in range(n):
        t0 = time.perf_counter()
        out = fn()
        times[i] = time.perf_counter() - t0
    return times, out


def best_of(fn, n: int = 5):
    """(the shortest of n runs in s, the last result): the figure least disturbed by the machine."""
    times, out = times_of(fn, n)
    return times.min(), out


@contextlib.contextmanager
def gait2354_folder():
    """A scratch copy of OpenSim's gait2354 example, as the working directory (its setup files
    name their inputs relative to themselves); yields its path."""
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:
        for p in G2354.iterdir():
            shutil.copy(p, tmp)
        os.chdir(tmp)
        try:
            yield Path(tmp)
        finally:
            os.chdir(cwd)


def derived_of(raw: Path, derived: Path, stages=()) -> Path:
    """RAW ingested and fitted into DERIVED, then run through ``stages`` (functions of DERIVED,
    e.g. kinematics.run), then capture_quality."""
    from pipeline.stages import fit, ingest
    from pipeline.store import quality
    ingest.run(raw, derived)
    fit.run(derived, raw=raw)
    for run in stages:
        run(derived)
    quality.refresh(derived)
    return derived


def sample_derived(tmp, stages=()) -> Path:
    """The shipped sample into tmp/derived (derived_of)."""
    return derived_of(ROOT / "raw", Path(tmp) / "derived", stages)
