"""Throughput of `gaitware all` (issue 10, issue 27): the sample's walk replicated to N captures
of one subject (BENCH_SCALE_CAPTURES, default 200), run from scratch on one worker (with its
profile) and on two local workers; then three triples on BENCH_SCALE_PAIR_CAPTURES (default 100),
each a run of two local workers between one of one worker and one of a 2-worker dask
LocalCluster (1w-local-dask, dask-local-1w, 1w-local-dask): the speed-up and dask against the
local pool are each the median of the three adjacent pairs. This machine's speed drifts by
10-30 % within minutes (docs/production.md), so a run is only compared with its neighbour.

Prints `bench: name = value unit` lines: captures per minute, frames per second end to end, the
speed-up, the per-capture cost of each stage's second half of units against its first (flat: the
cost does not grow with the run) and the hours 10,000 captures take at it, and the largest
worker's peak memory (and the largest of every process the run started).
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
FRAMES = 323                  # the sample walk's frames
N_PAIR = min(N, int(os.environ.get("BENCH_SCALE_PAIR_CAPTURES", "100")))
PROFILE = []


def run(raw: Path, derived: Path, *extra) -> tuple[float, float, float, str]:
    """(wall s, the largest worker's peak RSS MB as the progress lines report it, the largest
    peak RSS MB among every process the run started, the progress lines) of one `gaitware all`;
    with --profile among ``extra``, its run_profile is kept as PROFILE."""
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
    shutil.rmtree(derived)
    return wall, worker, peak, out.stderr


def halves(progress: str, least: int) -> float:
    """The seconds a unit took in the second half of each stage's units against the first, over
    the stages of ``least`` units or more (not the run's few walks of one subject), from a run's
    progress lines (``[stage] done/n ..., Xs elapsed``): 1 when the per-capture cost is flat.
    The first half holds the workers' start, the second each stage's tail, where one worker
    waits for the other's last unit."""
    last: dict[str, list] = {}
    for stage, done, n, el in re.findall(r"^\[(\w+)\] (\d+)/(\d+) \w+, \d+ failed, ([\d.]+)s elapsed", progress, re.M):
        last.setdefault(stage, []).append((int(done), int(n), float(el)))
    first_s = first_n = second_s = second_n = 0.0
    for lines in last.values():
        n = lines[-1][1]
        if n < least:
            continue
        done, _, el = next(x for x in lines if x[0] >= n / 2)
        first_s, first_n = first_s + el, first_n + done
        second_s, second_n = second_s + lines[-1][2] - el, second_n + n - done
    return (second_s / second_n) / (first_s / first_n)


def main():
    with tempfile.TemporaryDirectory() as tmp:
        raw, raw_pair = Path(tmp) / "raw", Path(tmp) / "raw_pair"
        src = ROOT / "raw" / "pycgm" / "subject01"
        for folder, n in ((raw, N), (raw_pair, N_PAIR)):
            sub = folder / "pycgm" / "subject01"
            sub.mkdir(parents=True)
            shutil.copy(src / "Static_trial.c3d", sub)
            for i in range(n):
                os.link(src / "Movement_trial.c3d", sub / f"Movement_{i:04d}.c3d")
        walls, workers, peaks = {}, [], []

        def timed(name, folder, n, extra):
            wall, worker, peak, progress = run(folder, Path(tmp) / "derived", *extra)
            walls.setdefault(name, []).append(wall)
            workers.append(worker)
            peaks.append(peak)
            print(f"  {name}: {n} captures in {wall:.1f} s ({n / wall * 60:.1f} captures/min, {FRAMES * n / wall:.0f} "
                  f"frames/s), largest worker {worker:.0f} MB, largest process so far {peak:.0f} MB", flush=True)
            return progress

        timed("1w", raw, N, ["-j", "1", "--profile"])
        flat = halves(timed("2w", raw, N, ["-j", "2"]), least=max(2, N // 2))
        for name in ("pair_1w", "local", "dask", "dask", "local", "pair_1w", "pair_1w", "local", "dask"):
            timed(name, raw_pair, N_PAIR, ["-j", "1"] if name == "pair_1w" else
                  ["-j", "2"] + (["--executor", "dask"] if name == "dask" else []))
    frames = FRAMES * N
    w1, w2 = walls["1w"][0], walls["2w"][0]
    pairs = [d / loc for d, loc in zip(walls["dask"], walls["local"])]
    speedups = [one / loc for one, loc in zip(walls["pair_1w"], walls["local"])]
    print(f"bench: make_all_captures = {N}")
    print(f"bench: make_all_captures_per_min = {N / w2 * 60:.1f} captures/min")
    print(f"bench: make_all_frames_per_s = {frames / w2:.0f} frames/s")
    print(f"bench: make_all_captures_per_min_1w = {N / w1 * 60:.1f} captures/min")
    print(f"bench: make_all_frames_per_s_1w = {frames / w1:.0f} frames/s")
    prof = PROFILE[0]
    for stage, g in prof[prof.stage != "run"].groupby("stage", sort=False):
        print(f"bench: stage_{stage}_ms_per_capture = {g.per_capture_ms.sum():.0f} ms "
              f"({', '.join(f'{r.part} {r.per_capture_ms:.0f}' for r in g.itertuples() if r.per_capture_ms >= 0.5)})")
    print(f"bench: parallel_speedup_2w = {float(np.median(speedups)):.2f} x  (median of {len(speedups)} adjacent pairs "
          f"of {N_PAIR} captures: {', '.join(f'{r:.2f}' for r in speedups)}; the {N} captures' runs, one after the "
          f"other: {w1 / w2:.2f})")
    print(f"bench: make_all_second_half_vs_first_2w = {flat:.2f} x  (per capture, each stage's second half of "
          f"units against its first; 1: flat)")
    print(f"bench: make_all_projected_h_10000_1w = {w1 / N * 10_000 / 3600:.1f} h")
    print(f"bench: make_all_projected_h_10000_2w = {w2 / N * 10_000 / 3600:.1f} h")
    print(f"bench: dask_vs_local_ratio = {float(np.median(pairs)):.2f} x  (median of {len(pairs)} adjacent pairs of "
          f"{N_PAIR} captures: {', '.join(f'{r:.2f}' for r in pairs)})")
    print(f"bench: peak_rss_mb_per_worker = {max(workers):.0f} MB")
    print(f"bench: peak_rss_mb_any_process = {max(peaks):.0f} MB")


if __name__ == "__main__":
    main()
