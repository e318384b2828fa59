"""Throughput of `gaitware all` (issue 10): the sample's walk replicated to N captures of one
subject (BENCH_SCALE_CAPTURES, default 200), run from scratch with 1 and 2 local workers and on a
2-worker dask LocalCluster (each 2-worker run twice, alternating; the shorter counts); captures
per minute, frames per second end to end, the speed-up and the largest process's peak memory. Prints `bench: name = value unit` lines.
"""
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common import ROOT

N = int(os.environ.get("BENCH_SCALE_CAPTURES", "200"))


def run(raw: Path, derived: Path, *extra) -> tuple[float, float]:
    """(wall s, peak RSS MB of the largest process it ran) of one `gaitware all`."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "pipeline", "all", "--raw", str(raw), "--derived", str(derived),
                          *extra], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    peak = max(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, before) / 1024.0
    return wall, peak


def main():
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "raw"
        sub = raw / "pycgm" / "subject01"
        sub.mkdir(parents=True)
        src = ROOT / "raw" / "pycgm" / "subject01"
        shutil.copy(src / "Static_trial.c3d", sub)
        for i in range(N):
            os.link(src / "Movement_trial.c3d", sub / f"Movement_{i:04d}.c3d")
        frames = 323 * N
        figures = {}
        # the local pool and dask twice each, alternating (the machine's speed drifts by minutes):
        # each figure is the shorter of its two runs
        runs = (("1w", ["-j", "1"]), ("2w", ["-j", "2"]), ("dask", ["-j", "2", "--executor", "dask"]),
                ("dask", ["-j", "2", "--executor", "dask"]), ("2w", ["-j", "2"]))
        for k, (name, extra) in enumerate(runs):
            wall, peak = run(raw, Path(tmp) / f"derived_{k}", *extra)
            shutil.rmtree(Path(tmp) / f"derived_{k}")
            best = figures.get(name, (np.inf, 0.0))
            figures[name] = (min(wall, best[0]), max(peak, best[1]))
            print(f"  {name}: {N} captures in {wall:.1f} s ({N / wall * 60:.1f} captures/min, {frames / wall:.0f} "
                  f"frames/s), largest process {peak:.0f} MB", flush=True)
    w1, w2, wd = figures["1w"][0], figures["2w"][0], figures["dask"][0]
    print(f"bench: make_all_captures = {N}")
    print(f"bench: make_all_captures_per_min = {N / w2 * 60:.1f} captures/min")
    print(f"bench: make_all_frames_per_s = {frames / w2:.0f} frames/s")
    print(f"bench: make_all_captures_per_min_1w = {N / w1 * 60:.1f} captures/min")
    print(f"bench: parallel_speedup_2w = {w1 / w2:.2f} x")
    print(f"bench: dask_vs_local_ratio = {wd / w2:.2f} x")
    print(f"bench: peak_rss_mb_per_worker = {max(p for _, p in figures.values()):.0f} MB")


if __name__ == "__main__":
    main()
