"""Throughput of `gaitware all` (issue 10): the sample's walk replicated to N captures of one
subject (BENCH_SCALE_CAPTURES, default 200), run from scratch with 1 and 2 local workers and on a
2-worker dask LocalCluster (each 2-worker setting twice, local-dask-dask-local, their mean
counts); captures per minute, frames per second end to end, the speed-up and the largest
worker's peak memory (and the largest of every process the run started). Prints `bench: name = value unit` lines.
"""
import os
import re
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
PROFILE = []


def run(raw: Path, derived: Path, *extra) -> tuple[float, float, float]:
    """(wall s, the largest worker's peak RSS MB as the progress lines report it, the largest
    peak RSS MB among every process the run started) of one `gaitware all`; with --profile among
    ``extra``, its run_profile is kept as PROFILE."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "pipeline", "all", "--raw", str(raw), "--derived", str(derived),
                          *extra], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    worker = max(float(m) for m in re.findall(r"worker peak (\d+) MB", out.stderr))
    if "--profile" in extra:
        import pandas as pd
        PROFILE.append(pd.read_parquet(derived / "tables" / "run_profile" / "run_profile.parquet"))
    peak = max(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, before) / 1024.0
    return wall, worker, peak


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
        walls, workers, peaks = {}, [], []
        # the 2-worker runs in the order local, dask, dask, local: the machine's speed drifts by
        # minutes (10-15 % between the two local runs), and the ratio of the sums cancels a
        # linear drift
        runs = (("1w", ["-j", "1", "--profile"]), ("2w", ["-j", "2"]), ("dask", ["-j", "2", "--executor", "dask"]),
                ("dask", ["-j", "2", "--executor", "dask"]), ("2w", ["-j", "2"]))
        for k, (name, extra) in enumerate(runs):
            wall, worker, peak = run(raw, Path(tmp) / f"derived_{k}", *extra)
            shutil.rmtree(Path(tmp) / f"derived_{k}")
            walls.setdefault(name, []).append(wall)
            workers.append(worker)
            peaks.append(peak)
            print(f"  {name}: {N} captures in {wall:.1f} s ({N / wall * 60:.1f} captures/min, {frames / wall:.0f} "
                  f"frames/s), largest worker {worker:.0f} MB, largest process so far {peak:.0f} MB", flush=True)
    w1, w2, wd = walls["1w"][0], float(np.mean(walls["2w"])), float(np.mean(walls["dask"]))
    print(f"bench: make_all_captures = {N}")
    print(f"bench: make_all_captures_per_min = {N / w2 * 60:.1f} captures/min")
    print(f"bench: make_all_frames_per_s = {frames / w2:.0f} frames/s")
    print(f"bench: make_all_captures_per_min_1w = {N / w1 * 60:.1f} captures/min")
    print(f"bench: make_all_frames_per_s_1w = {frames / w1:.0f} frames/s")
    prof = PROFILE[0]
    for stage, g in prof[prof.stage != "run"].groupby("stage", sort=False):
        print(f"bench: stage_{stage}_ms_per_capture = {g.per_capture_ms.sum():.0f} ms "
              f"({', '.join(f'{r.part} {r.per_capture_ms:.0f}' for r in g.itertuples() if r.per_capture_ms >= 0.5)})")
    print(f"bench: parallel_speedup_2w = {w1 / w2:.2f} x")
    print(f"bench: dask_vs_local_ratio = {wd / w2:.2f} x")
    print(f"bench: peak_rss_mb_per_worker = {max(workers):.0f} MB")
    print(f"bench: peak_rss_mb_any_process = {max(peaks):.0f} MB")


if __name__ == "__main__":
    main()
