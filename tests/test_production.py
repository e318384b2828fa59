"""Production behaviour (issue 10): one run at a time, a killed run leaves readable tables and is
completed by the next, incremental re-runs, odd names from files, and bad C3D files fuzzed from
real ones (hypothesis; more examples with `make fuzz`)."""
import os
import signal
import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import ROOT, two_walks_raw
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline import store
from pipeline.stages import fit, gait, ingest, kinematics, parallel
from pipeline.store import catalog

CLI = [sys.executable, "-m", "pipeline"]
FUZZ_EXAMPLES = int(os.environ.get("GAITWARE_FUZZ_EXAMPLES", "25"))


def test_a_second_run_on_the_same_derived_is_told_to_wait(tmp_path):
    derived = tmp_path / "derived"
    with store.run_lock(derived):
        out = subprocess.run(CLI + ["ingest", "--raw", str(ROOT / "raw"), "--derived", str(derived)],
                             capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and "another gaitware run holds" in out.stderr and "wait" in out.stderr
    assert not (derived / "tables").exists()          # it wrote nothing


TIMING = ("wall_s", "realtime_x", "_ms", "elapsed")     # columns that time the run, not its results


def _tables(derived) -> dict:
    """Every Parquet file under DERIVED/tables, its timing columns aside."""
    out = {}
    for f in sorted((derived / "tables").rglob("*.parquet")):
        df = pd.read_parquet(f)
        out[f.relative_to(derived).as_posix()] = df.drop(columns=[c for c in df if any(t in c for t in TIMING)])
    return out


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The tables of one uninterrupted ``gaitware all -j 1`` over the sample: what the other runs
    of this module must write."""
    clean = tmp_path_factory.mktemp("clean") / "derived"
    whole = subprocess.run(CLI + ["all", "--raw", str(ROOT / "raw"), "--derived", str(clean), "-j", "1"], cwd=ROOT,
                           capture_output=True, text=True)
    assert whole.returncode == 0, whole.stderr
    return _tables(clean)


def _same_tables(derived, expected):
    after = _tables(derived)
    assert sorted(after) == sorted(expected) and len(after) > 50
    for name, df in expected.items():
        pd.testing.assert_frame_equal(after[name], df, check_exact=True, obj=name)


def test_a_killed_run_leaves_readable_tables_and_the_next_completes_it(tmp_path, uninterrupted):
    """SIGKILL while simulate is writing (after its first walk's progress line, with walks still to
    do), then a re-run: every table equals an uninterrupted run's, row for row."""
    derived = tmp_path / "derived"
    cmd = CLI + ["all", "--raw", str(ROOT / "raw"), "--derived", str(derived), "-j", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    seen = []
    for line in proc.stderr:
        seen.append(line)
        if line.startswith("[simulate] 1/"):
            os.killpg(proc.pid, signal.SIGKILL)
            break
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "".join(seen[-5:])    # the kill landed: the run did not finish
    total = int(seen[-1].split("/")[1].split()[0])
    done_units = len(list((derived / "state" / "simulate").glob("*.json")))
    assert 1 <= done_units < total                     # mid-stage: some walks simulated, not all
    for f in (derived / "tables").rglob("*.parquet"):
        pq.read_table(f)                               # every file whole: writes are atomic
    rerun = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    assert not list(derived.rglob("*.tmp"))            # the killed run's temporaries are gone
    _same_tables(derived, uninterrupted)


def test_every_stage_on_a_dask_scheduler_writes_what_one_process_writes(tmp_path, uninterrupted):
    """``gaitware all --executor dask --scheduler ADDRESS`` against a running two-worker cluster:
    every per-capture and per-walk unit of every stage ran on the cluster's workers (the scheduler
    counts their tasks, one a chunk of units; fit, per subject, stays in the run's own process),
    and every table equals the one-process run's, row for row."""
    import re
    distributed = pytest.importorskip("distributed", reason="dask.distributed is not installed")
    derived = tmp_path / "derived"
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        run = subprocess.run(CLI + ["all", "--raw", str(ROOT / "raw"), "--derived", str(derived),
                                    "--executor", "dask", "--scheduler", cluster.scheduler_address],
                             cwd=ROOT, capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        ran = sum(p.state_counts["memory"] for p in cluster.scheduler.task_prefixes.values())
    units = {m[0]: int(m[1]) for m in re.findall(r"^\[(\w+)\] \d+/(\d+) ", run.stderr, flags=re.M)}
    assert {"ingest", "kinematics", "gait", "dynamics", "stabilize", "synthesize", "retarget", "simulate"} <= set(units)
    assert ran == sum(len(parallel.chunks(n, 2)) for stage, n in units.items() if stage != "fit")    # fit runs in the run's process
    _same_tables(derived, uninterrupted)


@pytest.fixture()
def two_captures(tmp_path):
    raw = two_walks_raw(tmp_path)
    derived = tmp_path / "derived"
    ingest.run(raw, derived)
    fit.run(derived, raw=raw)
    kinematics.run(derived)
    gait.run(derived)
    return raw, derived, raw / "pycgm" / "subject01"


def test_touching_one_capture_reruns_only_its_stages(two_captures, monkeypatch):
    raw, derived, sub = two_captures
    # Movement_trial: not the walk the subject's shoulders are placed on (its first, Movement_copy)
    blob = bytearray((sub / "Movement_trial.c3d").read_bytes())
    start = 512 * (int.from_bytes(blob[16:18], "little") - 1)     # the data section (float samples)
    for at in range(start, len(blob) - 4, 4 * 997):
        blob[at] ^= 0x01                               # the lowest mantissa bit of samples across it
    (sub / "Movement_trial.c3d").write_bytes(bytes(blob))
    assert ingest.run(raw, derived)["written"] == 1
    assert fit.run(derived, raw=raw)["written"] == 0
    assert kinematics.run(derived)["written"] == 1 and gait.run(derived)["written"] == 1
    assert kinematics.run(derived)["written"] == 0
    # a new version of a stage's code re-runs that stage for every capture, and only that stage
    monkeypatch.setattr(kinematics, "KINEMATICS_VERSION", kinematics.KINEMATICS_VERSION + "-next")
    assert kinematics.run(derived)["written"] == 2
    assert ingest.run(raw, derived)["written"] == 0


def test_an_option_change_reruns_what_it_changes_and_force_reruns_all(two_captures):
    """A new option value re-runs that stage's captures with their numbers changed; the same value
    again re-runs none; --force re-runs every capture and writes the same numbers."""
    from pipeline.core.joint_angles import KinematicsOptions
    raw, derived, _ = two_captures
    angles = lambda: pd.concat([pd.read_parquet(f) for f in sorted((derived / "tables" / "joint_angles").rglob("*.parquet"))])  # noqa: E731
    at_6hz = angles()
    assert kinematics.run(derived, KinematicsOptions(cutoff_hz=4.0))["written"] == 2
    at_4hz = angles()
    assert len(at_4hz) == len(at_6hz) and not np.allclose(at_4hz.angle_rad, at_6hz.angle_rad)
    assert kinematics.run(derived, KinematicsOptions(cutoff_hz=4.0))["written"] == 0
    assert gait.run(derived)["written"] == 2                     # its input changed under it
    assert kinematics.run(derived, KinematicsOptions(cutoff_hz=4.0), force=True)["written"] == 2
    pd.testing.assert_frame_equal(angles(), at_4hz)
    assert gait.run(derived)["written"] == 0                     # the same numbers: nothing downstream to redo


def test_a_refit_cascades_to_every_stage_that_used_the_body(two_captures):
    """A lab's new mass for the subject (its subject.toml) refits it, and every stage downstream
    of the body re-runs for both its captures: the joint loads follow the new segment masses."""
    from pipeline.stages import dynamics
    raw, derived, sub = two_captures
    assert dynamics.run(derived)["written"] == 2
    loads = lambda: pd.concat([pd.read_parquet(f) for f in sorted((derived / "tables" / "joint_loads").rglob("*.parquet"))])  # noqa: E731
    before = loads()
    (sub / "subject.toml").write_text("mass_kg = 95.0\n")
    assert fit.run(derived, raw=raw)["written"] == 1
    segs = pd.concat([pd.read_parquet(f) for f in (derived / "tables" / "segments").rglob("*.parquet")])
    assert segs[segs.masses == "de_leva"].mass_kg.sum() == pytest.approx(95.0)
    assert kinematics.run(derived)["written"] == 2 and gait.run(derived)["written"] == 2
    assert dynamics.run(derived)["written"] == 2
    after = loads()
    assert len(after) == len(before) and not np.allclose(after.torque_nm.fillna(0), before.torque_nm.fillna(0))
    assert dynamics.run(derived)["written"] == 0


def test_odd_names_from_files_stay_inside_derived_and_query_cleanly(tmp_path):
    from pipeline.body import human
    from pipeline.core import phantom
    body = phantom.phantom_body(1.70, 68.0, "M", marker_set="plugingait_fullbody")
    model = human.build_model(body)
    name = "O'Brien; DROP TABLE captures; --" + "x" * 150
    subj = tmp_path / "raw" / "lab 'one'" / name[:120]
    subj.mkdir(parents=True)
    phantom.write_c3d(subj / "walk 'a'.c3d", body, phantom.standing(model, body, 20), 100.0,
                      params=phantom.file_params(body, "plugingait_fullbody"))
    derived = tmp_path / "derived"
    s = ingest.run(tmp_path / "raw", derived)
    assert s["ok"] == 1
    catalog.build(derived)
    for f in derived.rglob("*"):
        assert derived in f.resolve().parents and len(f.name) <= 255
    con = catalog.connect(derived)
    cid, subject, sid = con.execute("SELECT capture_id, subject_name, subject_id FROM captures").fetchone()
    assert subject == name[:120] and sid.startswith("lab__one_.O_Brien__DROP_TABLE")
    assert con.execute("SELECT count(*) FROM markers WHERE capture_id = ?", [cid]).fetchone()[0] > 0


def test_a_capture_of_two_frames_is_a_clear_error(tmp_path):
    from pipeline.body import human
    from pipeline.core import phantom
    body = phantom.phantom_body(1.70, 68.0, "M", marker_set="plugingait_fullbody")
    model = human.build_model(body)
    subj = tmp_path / "raw" / "lab" / "s1"
    subj.mkdir(parents=True)
    params = phantom.file_params(body, "plugingait_fullbody")
    phantom.write_c3d(subj / "static.c3d", body, phantom.standing(model, body, 60), 100.0, params=params)
    phantom.write_c3d(subj / "walk.c3d", body, phantom.walking(model, body, 2, 100.0), 100.0, params=params)
    s = ingest.run(tmp_path / "raw", tmp_path / "derived")
    caps = pd.read_parquet(tmp_path / "derived" / "tables" / "captures" / "captures.parquet").set_index("trial")
    assert s["ok"] == 1 and caps.loc["static", "status"] == "ok"
    assert caps.loc["walk", "status"] == "failed" and caps.loc["walk", "error"].startswith("walk.c3d: 2 frame(s)")


BLOB = (ROOT / "raw" / "opensim" / "subject01" / "walking2.c3d").read_bytes()


@st.composite
def mutated(draw):
    blob = bytearray(BLOB)
    kind = draw(st.sampled_from(["truncate", "header", "parameters", "counts", "nan"]))
    if kind == "truncate":
        blob = blob[:draw(st.integers(0, len(blob) - 1))]
    elif kind == "header":
        for _ in range(draw(st.integers(1, 8))):
            blob[draw(st.integers(0, 511))] = draw(st.integers(0, 255))
    elif kind == "parameters":
        start = 512 * (blob[0] - 1) if blob[0] else 512
        for _ in range(draw(st.integers(1, 16))):
            blob[draw(st.integers(start, min(start + 4096, len(blob) - 1)))] = draw(st.integers(0, 255))
    elif kind == "counts":
        at = draw(st.sampled_from([2, 4, 6, 8, 20]))          # point count, analog, first/last frame, rate
        blob[at:at + 2] = draw(st.integers(0, 65535)).to_bytes(2, "little")
    else:
        import struct
        nan = struct.pack("<f", float(draw(st.sampled_from(["nan", "inf", "-inf"]))))
        for _ in range(draw(st.integers(1, 50))):
            at = draw(st.integers(len(blob) // 2, len(blob) - 4)) & ~3
            blob[at:at + 4] = nan
    return kind, bytes(blob)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")     # inf and NaN samples are the point
@settings(max_examples=FUZZ_EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                             HealthCheck.too_slow])
@given(case=mutated())
def test_mutated_c3d_files_end_ok_or_failed_with_a_reason(tmp_path_factory, case):
    kind, blob = case
    root = tmp_path_factory.mktemp("fuzz")
    sub = root / "raw" / "lab" / "s1"
    sub.mkdir(parents=True)
    (sub / "mutant.c3d").write_bytes(blob)
    t0 = time.monotonic()
    tracemalloc.start()
    try:
        s = ingest.run(root / "raw", root / "derived")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.monotonic() - t0 < 30, kind
    # memory (numpy's and Python's allocations): measured 12.4 MB at most over 150 mutants of
    # this 1.4 MB file; an absurd count or pointer must fail before it allocates for it
    assert peak < 64 * 2 ** 20, (kind, peak)
    cap = pd.read_parquet(root / "derived" / "tables" / "captures" / "captures.parquet").iloc[0]
    assert s["ok"] + s["failed"] == 1
    assert cap.status in ("ok", "failed") and (cap.status == "ok" or (cap.error and "mutant.c3d" in cap.error)), cap
