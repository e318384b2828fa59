"""The run profile (pipeline/io/timing.py, pipeline/stages/profile.py): where `gaitware all
--profile` says the time went, against the clock of the process that ran it."""
import subprocess
import sys
import time

import pyarrow.parquet as pq
import pytest
from conftest import ROOT

from pipeline.io import timing
from pipeline.stages import profile
from pipeline.store import catalog, schema


def test_parts_are_exclusive_and_add_up_to_what_they_timed():
    """A part inside another counts for the inner part only: 30 ms of "read" inside 80 ms of
    "kernel" is read 30, kernel 50; the decorator times every call."""
    timing.take()
    sleep = timing.timed("read")(time.sleep)
    with timing.stage("demo"):
        t0 = time.perf_counter()
        with timing.part("kernel"):
            time.sleep(0.05)
            sleep(0.03)
        total = time.perf_counter() - t0
    got = timing.take()
    assert got[("demo", "read")][0] == pytest.approx(0.03, abs=0.01) and got[("demo", "read")][1] == 1
    assert got[("demo", "kernel")][0] == pytest.approx(0.05, abs=0.01)
    assert got[("demo", "kernel")][0] + got[("demo", "read")][0] == pytest.approx(total, abs=1e-4)
    assert timing.take() == {}


def test_a_helper_thread_s_parts_belong_to_the_part_that_waits_for_it_and_a_staged_thread_times_its_own():
    """Threads that help a part (the catalog's compactions) count inside it, not again as parts of
    their own; a thread that enters a stage (a dask worker's) times its parts as the main thread
    does, each thread on a stack of its own."""
    from concurrent.futures import ThreadPoolExecutor
    timing.take()
    sleep = timing.timed("write")(time.sleep)

    def staged():
        with timing.stage("worker"), timing.part("kernel"):
            sleep(0.02)

    with timing.stage("demo"):
        t0 = time.perf_counter()
        with timing.part("catalog"), ThreadPoolExecutor(3) as pool:
            list(pool.map(sleep, [0.04] * 3))
            pool.submit(staged).result()
        total = time.perf_counter() - t0
    got = timing.take()
    assert got[("demo", "catalog")][0] == pytest.approx(total, abs=5e-3) and ("demo", "write") not in got, got
    assert got[("worker", "write")][0] == pytest.approx(0.02, abs=0.01) and got[("worker", "kernel")][1] == 1, got
    assert got[("worker", "kernel")][0] < 0.015, got


def test_a_profiled_run_accounts_for_its_wall_time(tmp_path):
    """`gaitware all -j 1 --profile --strips` on the sample: its run_profile file has the table's
    contract, every stage of the run has parts in
    run_profile (no "before" replays without --before), their sum is the run's wall time less what was not measured (the imports
    before the run began, a few percent), never more, and the printed breakdown says the same."""
    derived = tmp_path / "derived"
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "pipeline", "all", "--raw", str(ROOT / "raw"), "--derived",
                          str(derived), "-j", "1", "--profile", "--strips"], cwd=ROOT, capture_output=True, text=True)
    outside = time.perf_counter() - t0
    assert out.returncode == 0, out.stderr
    path = derived / "tables" / "run_profile" / "run_profile.parquet"
    assert pq.read_schema(path).remove_metadata().equals(schema.arrow_schema("run_profile"))
    con = catalog.connect(derived)
    df = con.execute("SELECT * FROM run_profile").df()
    replayed = con.execute("SELECT DISTINCT trajectory FROM simulation").fetchall()
    con.close()
    assert replayed == [("after",)]       # the "before" replays only with --before (issue 27)
    wall = df.loc[df.stage == "run", "seconds"].item()
    parts = df[df.stage != "run"]
    assert set(parts.stage) == set(profile.ORDER)
    assert {"read", "write", "kernel", "physics", "render", "mcap", "model", "catalog"} <= set(parts.part)
    assert wall <= outside and 0.9 * wall <= parts.seconds.sum() <= wall * 1.001
    assert (df.captures == 3).all() and (df.per_capture_ms - 1e3 * df.seconds / 3).abs().max() < 1e-9
    simulate = parts[parts.stage == "simulate"].set_index("part")
    assert f"  simulate: {simulate.per_capture_ms.sum():.0f} ms" in out.stdout
