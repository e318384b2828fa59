"""Stages over worker processes (-j N) and a dask.distributed cluster give the same tables as one
process (pipeline/stages/parallel.py)."""
import os
import shutil

import pandas as pd
import pytest
from conftest import two_walks_raw

from pipeline.stages import dynamics, fit, gait, ingest, kinematics, parallel, stabilize

STAGES = (kinematics.run, gait.run, dynamics.run, stabilize.run)


@pytest.fixture(scope="module")
def two_walks(tmp_path_factory):
    """The sample's Plug-in Gait subject with its walk twice (two captures to share out)."""
    root = tmp_path_factory.mktemp("par")
    raw = two_walks_raw(root)
    derived = root / "serial"
    ingest.run(raw, derived)
    fit.run(derived, raw=raw)
    base = root / "base"
    shutil.copytree(derived, base)           # ingested and fitted, before the per-capture stages
    for run in STAGES:
        assert run(derived)["failed"] == 0
    return base, derived


def _tables(derived):
    out = {}
    for p in sorted((derived / "tables").rglob("*.parquet")):
        if p.parts[-3] not in ("captures", "subjects", "stage_failures"):
            d = pd.read_parquet(p)
            out[p.relative_to(derived).as_posix()] = d.drop(columns=[c for c in d if c.endswith("_ms")])  # wall times
    return out


def _same(a, b):
    assert a.keys() == b.keys() and len(a) > 10
    for k in a:
        pd.testing.assert_frame_equal(a[k], b[k], check_exact=False, rtol=1e-9, atol=1e-12, obj=k)


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_workers_write_what_one_process_writes(two_walks, tmp_path, executor, monkeypatch):
    base, serial = two_walks
    # another test's default LocalCluster may have left dask's value in this process
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    work = tmp_path / "derived"
    shutil.copytree(base, work)
    with parallel.settings(jobs=2, executor=executor) as s:
        assert (s.client is not None) == (executor == "dask")
        if s.client is not None:
            # the workers take this process's environment, not the nanny's MALLOC_TRIM_THRESHOLD_
            # (which it would set here too): fixed glibc thresholds, an mmap and its page faults
            # for every array over 128 kB
            env = s.client.run(lambda: os.environ.get("MALLOC_TRIM_THRESHOLD_"))
            assert len(env) == 2 and set(env.values()) == {None} and "MALLOC_TRIM_THRESHOLD_" not in os.environ, env
        for run in STAGES:
            r = run(work)
            assert r["captures"] == 2 and r["failed"] == 0
    _same(_tables(serial), _tables(work))


@pytest.mark.parametrize("n,workers", [(0, 2), (1, 2), (2, 2), (7, 1), (40, 2), (200, 2), (1001, 8)])
def test_chunks_take_every_unit_once_in_order_large_first_and_single_at_the_end(n, workers):
    spans = parallel.chunks(n, workers)
    if not n:
        assert spans == []
        return
    starts, stops = [a for a, _ in spans], [b for _, b in spans]
    assert starts == [0, *stops[:-1]] and stops[-1] == n
    sizes = [b - a for a, b in spans]
    assert all(1 <= s <= parallel.MOST_PER_CHUNK for s in sizes) and sizes == sorted(sizes, reverse=True)
    if n > 4 * workers:
        # the last 4 x workers units go one by one: no worker waits on another's chunk at the end
        assert sizes[-4 * workers:] == [1] * (4 * workers)
    if n >= 8 * parallel.MOST_PER_CHUNK * workers:
        assert sizes[0] == parallel.MOST_PER_CHUNK and len(spans) < n / 2


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_units_in_chunks_come_back_in_their_order_from_every_worker(executor, capsys, monkeypatch):
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)

    def unit(i):
        import time
        time.sleep(0.02)          # long enough that both workers take chunks
        return i, os.getpid()

    with parallel.settings(jobs=2, executor=executor):
        out = parallel.run_units("t", [(unit, (i,)) for i in range(40)], failed=lambda r: r[0] % 13 == 0)
    assert [i for i, _ in out] == list(range(40))
    assert len({pid for _, pid in out}) == 2 and os.getpid() not in {pid for _, pid in out}
    lines = capsys.readouterr().err.strip().splitlines()
    assert 1 < len(lines) < 40 and lines[-1].startswith("[t] 40/40 captures, 4 failed")     # one line a chunk
