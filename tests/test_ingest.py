"""The ingest stage end to end: the shipped sample, bad input, idempotence, real fixtures."""
import os
import shutil
import subprocess
import sys

import duckdb
import numpy as np
import pandas as pd
import pytest
from conftest import ROOT, shared_path

from pipeline.stages import ingest
from pipeline.store import catalog


def q(derived, sql):
    con = catalog.connect(derived)
    try:
        return con.execute(sql).df()
    finally:
        con.close()


def test_sample_ingests_completely(sample_db):
    derived, summary = sample_db
    assert summary == {"captures": 4, "ok": 4, "failed": 0, "written": 4, "notes": []}
    cap = q(derived, "SELECT * FROM captures ORDER BY capture_id").set_index("trial")
    assert cap.loc["Static_trial", "kind"] == "static" and cap.loc["Movement_trial", "kind"] == "dynamic"
    assert cap.loc["walking2", "kind"] == "dynamic"
    assert cap.loc["Movement_trial", "body_mass_kg"] == 85.0
    assert cap.loc["Movement_trial", "height_m"] == pytest.approx(1.679)
    assert cap.loc["Movement_trial", "leg_length_left_m"] == pytest.approx(0.877)
    assert cap.loc["Movement_trial", "first_frame"] == 695
    assert cap.loc["walking2", "point_rate_hz"] == 250 and cap.loc["walking2", "analog_rate_hz"] == 2000
    assert cap.loc["Movement_trial", "plate_count"] == 4
    assert cap.loc["Movement_trial", "manufacturer"] == "Vicon"
    # model outputs are kept apart from markers
    mo = q(derived, "SELECT DISTINCT output, kind, unit FROM model_outputs")
    assert {"LKneeAngles", "LHipMoment", "LAnklePower"} <= set(mo.output)
    assert set(mo.loc[mo.output == "LKneeAngles", "unit"]) == {"deg"}
    mk = q(derived, "SELECT DISTINCT marker FROM markers WHERE capture_id LIKE 'pycgm%'")
    assert "LKneeAngles" not in set(mk.marker) and "LASI" in set(mk.marker)


def test_invalid_markers_are_null_not_zero(sample_db):
    derived, _ = sample_db
    r = q(derived, "SELECT count(*) AS n, count(x_m) AS valid, sum(CASE WHEN x_m = 0 AND y_m = 0 AND z_m = 0 "
                   "THEN 1 ELSE 0 END) AS zeros, min(residual_m) AS rmin FROM markers")
    assert r.zeros[0] == 0 and 0 < r.valid[0] < r.n[0] and r.rmin[0] >= 0


def test_point_rate_plates_join_markers(sample_db):
    derived, _ = sample_db
    r = q(derived, """SELECT c.capture_id, max(f.fz_n) AS peak, count(f.cop_x_m) AS loaded, count(*) AS n
                      FROM force_plates_point f JOIN captures c USING (capture_id)
                      WHERE c.kind = 'dynamic' GROUP BY ALL""")
    assert (r.peak > 700).all() and (r.loaded > 50).all()  # body weight-scale steps on the plates
    fp = q(derived, "SELECT DISTINCT frame FROM force_plates_point WHERE capture_id = 'opensim.subject01.walking2'")
    mk = q(derived, "SELECT DISTINCT frame FROM markers WHERE capture_id = 'opensim.subject01.walking2'")
    assert set(fp.frame) == set(mk.frame)


def _copy_raw(tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(ROOT / "raw", raw)
    return raw


def test_rerun_rewrites_nothing_and_tracks_changes(tmp_path):
    raw, derived = _copy_raw(tmp_path), tmp_path / "derived"
    first = ingest.run(raw, derived)
    catalog.build(derived)
    files = {p: p.stat().st_mtime_ns for p in derived.rglob("*") if p.is_file() and p.name != ".lock"}
    again = ingest.run(raw, derived)
    assert again["written"] == 0 and not catalog.build(derived)
    assert files == {p: p.stat().st_mtime_ns for p in derived.rglob("*") if p.is_file() and p.name != ".lock"}
    # a bad file costs nothing else and is recorded with its reason
    (raw / "pycgm" / "subject01" / "broken.c3d").write_bytes(b"\x02P" + b"\x00" * 100)
    third = ingest.run(raw, derived)
    assert third == {"captures": 5, "ok": 4, "failed": 1, "written": 1, "notes": []}
    catalog.build(derived)
    bad = q(derived, "SELECT * FROM captures WHERE status = 'failed'")
    assert bad.relpath.tolist() == ["pycgm/subject01/broken.c3d"]
    assert bad.error[0].startswith("broken.c3d:") and "too short" in bad.error[0]
    # a vanished capture takes its outputs with it
    os.unlink(raw / "opensim" / "subject01" / "walking5.c3d")
    ingest.run(raw, derived)
    catalog.build(derived)
    assert not list(derived.rglob("opensim.subject01.walking5.parquet"))
    assert q(derived, "SELECT count(*) AS n FROM markers WHERE capture_id LIKE '%walking5'").n[0] == 0
    assert first["ok"] == 4


def test_truncated_and_absurd_headers_fail_cleanly(tmp_path):
    raw = tmp_path / "raw" / "lab" / "s1"
    raw.mkdir(parents=True)
    blob = (ROOT / "raw" / "opensim" / "subject01" / "walking2.c3d").read_bytes()
    (raw / "half.c3d").write_bytes(blob[: len(blob) // 2])
    big = bytearray(blob)
    big[8:10] = (65535).to_bytes(2, "little")  # header last frame
    (raw / "huge.c3d").write_bytes(bytes(big))
    s = ingest.run(tmp_path / "raw", tmp_path / "derived")
    assert s["failed"] == 2
    cap = pd.read_parquet(tmp_path / "derived" / "tables" / "captures" / "captures.parquet").set_index("trial")
    assert "truncated or corrupt" in cap.loc["half", "error"] and cap.loc["half", "error"].startswith("half.c3d")
    assert "declares" in cap.loc["huge", "error"]


def test_every_format_fixture_is_ok_or_failed_with_a_reason(tmp_path):
    formats = shared_path("formats")
    s = ingest.run(formats, tmp_path / "d")
    cap = pd.read_parquet(tmp_path / "d" / "tables" / "captures" / "captures.parquet")
    assert s["captures"] == len(cap) > 100
    assert set(cap.status) == {"ok", "failed"}
    failed = cap[cap.status == "failed"]
    assert failed.error.notna().all()
    for _, r in failed.iterrows():
        assert r.error.startswith(os.path.basename(r.relpath) + ":"), r.error
        assert "unreadable" not in r.error, r.error  # every failure is understood, not a crash
    assert len(failed) <= 6, failed[["relpath", "error"]].to_string()
    ok = cap[cap.status == "ok"]
    assert (ok.frame_count > 0).all()


def test_duplicated_parameter_files_are_kept_with_a_warning(tmp_path):
    raw = tmp_path / "raw" / "pig" / "s"
    raw.mkdir(parents=True)
    src = shared_path("plugingait", "PiG_Motion-FlatFoot-One.c3d")
    shutil.copy(src, raw)
    ingest.run(tmp_path / "raw", tmp_path / "d")
    cap = pd.read_parquet(tmp_path / "d" / "tables" / "captures" / "captures.parquet").iloc[0]
    assert cap.status == "ok" and "BODYMASS" in cap.warnings
    assert cap.body_mass_kg > 20


def test_plugingait_fixtures_all_ingest_with_events(tmp_path):
    s = ingest.run(shared_path("plugingait"), tmp_path / "d")
    assert s["failed"] == 0 and s["ok"] == 21
    import pyarrow.parquet as pq

    from pipeline.store import schema
    for f in (tmp_path / "d" / "tables" / "events").rglob("*.parquet"):
        assert pq.read_schema(f).remove_metadata().equals(schema.arrow_schema("events"))
    ev = pd.read_parquet(tmp_path / "d" / "tables" / "events")
    assert {"left", "right"} <= set(ev.side) and {"Foot Strike", "Foot Off"} <= set(ev.event)
    assert (ev.time_s > 0).all()


def test_opensim_trc_with_grf_is_a_capture(tmp_path):
    s = ingest.run(shared_path("opensim-gait2354"), tmp_path / "d")
    assert s == {"captures": 2, "ok": 2, "failed": 0, "written": 2, "notes": []}
    cap = pd.read_parquet(tmp_path / "d" / "tables" / "captures" / "captures.parquet").set_index("trial")
    assert cap.loc["subject01_walk1", "marker_count"] == 41 and cap.loc["subject01_walk1", "frame_count"] == 151
    assert cap.loc["subject01_static", "kind"] == "static" and cap.loc["subject01_walk1", "kind"] == "dynamic"
    mk = pd.read_parquet(tmp_path / "d" / "tables" / "markers")
    asis = mk[(mk.marker == "R.ASIS") & (mk.capture_id.str.contains("walk1"))]
    assert asis.z_m.between(0.8, 1.2).all()  # z is up after the rotation from OpenSim's y-up
    fp = pd.read_parquet(tmp_path / "d" / "tables" / "force_plates_point")
    assert set(fp.plate) == {1, 2} and fp.fz_n.max() > 600 and fp.fz_n.min() > -50
    # the reaction is applied at its CoP near the foot: within 0.3 m of the heel markers
    heel = mk[mk.capture_id.str.contains("walk1") & (mk.marker == "R.Heel")].set_index("frame")
    r = fp[(fp.plate == 1) & (fp.fz_n > 400)].set_index("frame")
    d = np.hypot(r.cop_x_m - heel.x_m.reindex(r.index), r.cop_y_m - heel.y_m.reindex(r.index))
    assert d.notna().sum() > 10 and d.median() < 0.3


def test_duckdb_answers_from_inside_derived_and_with_its_search_path(tmp_path, sample_db):
    """The views name their files relative to DERIVED (pipeline/store/catalog.py): a stock client
    reads them from inside DERIVED, or from anywhere with DuckDB's file_search_path set to it."""
    derived, _ = sample_db
    moved = tmp_path / "elsewhere" / "derived"
    shutil.copytree(derived, moved)
    code = ("import duckdb; c = duckdb.connect('gait.duckdb', read_only=True); "
            "print(c.execute('SELECT count(*) FROM markers').fetchone()[0])")
    n = subprocess.run([sys.executable, "-c", code], cwd=moved, capture_output=True, text=True, check=True)
    con = duckdb.connect(str(moved / "gait.duckdb"), read_only=True)
    views = con.execute("SELECT sql FROM duckdb_views() WHERE view_name = 'markers'").fetchone()[0]
    assert str(tmp_path) not in views and str(derived) not in views and "'tables/markers/**/*.parquet'" in views
    con.execute(f"SET file_search_path = '{moved}'")
    assert con.execute("SELECT count(*) FROM markers").fetchone()[0] == int(n.stdout) > 100_000
    con.close()


def _tables(derived, name):
    return pd.read_parquet(derived / "tables" / name).sort_values(["capture_id", "frame", "marker"]
                                                                 if name == "markers" else "capture_id")


def test_raw_at_a_url_ingests_as_the_folder_does(tmp_path, sample_db):
    """RAW as an fsspec URL (here fsspec's in-memory filesystem, which stands for s3:// and the
    like: each file is fetched, read and dropped) gives the same captures, byte for byte, as
    the folder; an OpenSim TRC brings its _grf.mot and ExternalLoads xml along."""
    import fsspec

    from pipeline.io import labconfig
    fs = fsspec.filesystem("memory")
    for src, dst in ((ROOT / "raw", "/lab/raw"), (shared_path("opensim-gait2354"), "/lab/g2354/opensim/s1")):
        for p in src.rglob("*"):
            if p.is_file():
                fs.pipe_file(f"{dst}/{p.relative_to(src).as_posix()}", p.read_bytes())
    fs.pipe_file("/lab/raw/pycgm/subject01/subject.toml", b"mass_kg = 84.0\n")
    try:
        s = ingest.run("memory://lab/raw", tmp_path / "d")
        assert s == {"captures": 4, "ok": 4, "failed": 0, "written": 4, "notes": []}
        derived, _ = sample_db
        cols = ["capture_id", "relpath", "sha256", "size_bytes", "frame_count", "marker_count", "plate_count", "kind"]
        pd.testing.assert_frame_equal(_tables(tmp_path / "d", "captures")[cols].reset_index(drop=True),
                                      _tables(derived, "captures")[cols].reset_index(drop=True))
        a, b = _tables(tmp_path / "d", "markers"), _tables(derived, "markers")
        assert len(a) == len(b) > 100_000 and np.array_equal(a.x_m.to_numpy(), b.x_m.to_numpy(), equal_nan=True)
        # a second run fetches each file again to hash it, and rewrites nothing
        assert ingest.run("memory://lab/raw", tmp_path / "d")["written"] == 0
        assert labconfig.subject_toml("memory://lab/raw", "pycgm/subject01")[0] == "mass_kg = 84.0\n"
        assert labconfig.subject_toml("memory://lab/raw", "opensim/subject01")[0] is None
        g = ingest.run("memory://lab/g2354", tmp_path / "g")
        assert g["ok"] == 2
        # the OpenSim Scale setup beside the static names its subject and mass, read at the URL too
        cap = pd.read_parquet(tmp_path / "g" / "tables" / "captures").set_index("trial")
        assert cap.loc["subject01_static", "body_mass_kg"] == 72.6 and set(cap.subject_name) == {"subject01"}
        fp = pd.read_parquet(tmp_path / "g" / "tables" / "force_plates_point")
        assert set(fp.plate) == {1, 2} and fp.fz_n.max() > 600      # the GRF came with the TRC
        with pytest.raises(FileNotFoundError, match="memory://lab/nothing"):
            ingest.run("memory://lab/nothing", tmp_path / "n")
    finally:
        fs.rm("/lab", recursive=True)


def test_derived_at_a_url_is_refused(tmp_path):
    out = subprocess.run([sys.executable, "-m", "pipeline", "ingest", "--raw", str(ROOT / "raw"), "--derived",
                          "s3://bucket/derived"], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode != 0 and "DERIVED s3://bucket/derived: a URL" in out.stderr
    assert not any(tmp_path.iterdir())


def test_an_opensim_ik_setup_s_weights_and_its_inverse_kinematics_as_read(tmp_path):
    """read_setup: an IK setup's marker tasks as weights (a task not applied weighs 0), None for
    a setup whose tasks are not in the file; storage_outputs: OpenSim's coordinates at the
    marker frames of their times (from the TRC's first time), radians turned to degrees where the
    file says inDegrees=no, translations in m, rows past the capture left out;
    an ID setup's walk and results; an ID storage at its own time step interpolated at the
    frames inside its span, its moments in N m whatever inDegrees says."""
    from pipeline.io import opensim_files
    tasks = ("<IKTaskSet><objects><IKMarkerTask name='A'><apply>true</apply><weight>10</weight></IKMarkerTask>"
             "<IKMarkerTask name='B'><apply>false</apply><weight>1</weight></IKMarkerTask></objects></IKTaskSet>")
    doc = "<OpenSimDocument><InverseKinematicsTool name='s1'>{}<marker_file>walk.trc</marker_file>" \
          "</InverseKinematicsTool></OpenSimDocument>"
    st = opensim_files.read_setup(doc.format(tasks), "setup.xml")
    assert st["marker_weights"] == {"A": 10.0, "B": 0.0} and st["marker_files"] == ["walk.trc"]
    assert opensim_files.read_setup(doc.format("<IKTaskSet file='tasks.xml'/>"), "s.xml")["marker_weights"] is None
    mot = tmp_path / "walk_ik.mot"
    mot.write_text("walk\nversion=1\nnRows=4\nnColumns=3\ninDegrees=no\nendheader\ntime\tknee_angle_r\tpelvis_tx\n"
                   "0.5\t0.1\t1.0\n0.5251\t0.2\t1.1\n0.5499\t0.3\t1.2\n0.575\t0.4\t1.3\n0.6\t0.5\t1.4\n")
    out = opensim_files.storage_outputs(opensim_files.read_mot(mot), "c", 40.0, 4, t0=0.5)
    knee = out[out.output == "opensim:knee_angle_r"]
    assert knee.frame.tolist() == [1, 2, 3, 4] and knee.x.tolist() == pytest.approx(np.degrees([0.1, 0.2, 0.3, 0.4]))
    assert (knee.unit == "deg").all() and (out[out.output == "opensim:pelvis_tx"].x.tolist() == [1.0, 1.1, 1.2, 1.3])
    id_doc = ("<OpenSimDocument><InverseDynamicsTool name='s1_walk'><results_directory> Results\\ID </results_directory>"
              "<coordinates_file>s1_walk_ik.mot</coordinates_file><output_gen_force_file>id.sto</output_gen_force_file>"
              "</InverseDynamicsTool></OpenSimDocument>")
    st = opensim_files.read_setup(id_doc, "id.xml")
    assert st["marker_files"] == ["s1_walk.trc"] and st["id_results"] == "Results/ID/id.sto"
    assert st["subject"] is None                      # the tool is named for its walk
    sto = opensim_files.parse_storage("ID\ninDegrees=no\nendheader\ntime\tknee_angle_r_moment\tpelvis_tx_force\n"
                                      "0.49\t10\t1\n0.51\t20\t2\n0.53\t30\t3\n0.55\t40\t4\n", "id.sto")
    out = opensim_files.storage_outputs(sto, "c", 40.0, 4, t0=0.5)
    knee = out[out.output == "opensim:knee_angle_r_moment"]
    assert knee.frame.tolist() == [1, 2, 3] and knee.x.tolist() == pytest.approx([15.0, 27.5, 40.0])
    assert (knee.unit == "N m").all() and (out[out.output == "opensim:pelvis_tx_force"].unit == "N").all()


def test_a_bad_reference_beside_a_walk_is_a_note_and_a_setup_naming_other_markers_an_error(tmp_path):
    """OpenSim's gait2354 folder with a broken subject01_walk1_ik.mot beside the walk: the walk is
    ingested, with a note, and no reference; with an IK setup whose tasks name none of the walk's
    labels, the kinematics stage fails the walk naming the setup (never angles fitted to nothing)."""
    import shutil

    from pipeline.stages import fit, kinematics
    raw = tmp_path / "raw"
    shutil.copytree(shared_path("opensim-gait2354"), raw / "g")
    (raw / "g" / "subject01_walk1_ik.mot").write_text("no header here\n")
    s = ingest.run(raw, tmp_path / "d")
    assert s["ok"] == 2
    cap = pd.read_parquet(tmp_path / "d" / "tables" / "captures" / "captures.parquet").set_index("trial")
    assert "subject01_walk1_ik.mot: not read" in cap.loc["subject01_walk1", "warnings"]
    setup = raw / "g" / "subject01_Setup_IK.xml"
    setup.write_text(setup.read_text().replace('IKMarkerTask name="', 'IKMarkerTask name="X_'))
    ingest.run(raw, tmp_path / "d")
    fit.run(tmp_path / "d", raw=raw)
    assert kinematics.run(tmp_path / "d")["failed"] == 1
    failures = pd.read_parquet(next((tmp_path / "d" / "tables" / "stage_failures").rglob("*.parquet")))
    assert failures.error.str.contains("subject01_Setup_IK.xml weighs 0 of the capture's markers").any(), failures


def test_an_opensim_id_setup_names_its_walk_and_results_and_a_foot_body_its_side():
    """read_setup of an InverseDynamicsTool: its coordinates file names the walk (the tool's name
    only without one), a results folder saved absolute by the GUI is the folder of that name
    beside the setup, one that leaves the setup's folder gives none; body_side knows a foot body's
    side and nothing of other bodies; a storage at the capture's rate with times rounded to the
    millisecond (60 Hz: steps of 16 and 17 ms) is taken at its frames, not interpolated; times
    that do not increase are an error."""
    from pipeline.io import opensim_files

    def setup(name, coords, folder):
        return opensim_files.read_setup(
            f"<OpenSimDocument><InverseDynamicsTool name='{name}'><results_directory>{folder}</results_directory>"
            f"<coordinates_file>{coords}</coordinates_file></InverseDynamicsTool></OpenSimDocument>", "id.xml")
    st = setup("s1_walk1", "C:\\data\\s1_walk2_ik.mot", "C:\\Users\\me\\Results")
    assert st["marker_files"] == ["s1_walk2.trc"] and st["id_results"] == "Results/inverse_dynamics.sto"
    assert setup("s1_walk1", "Unassigned", "./out")["marker_files"] == ["s1_walk1.trc"]
    assert setup("s1_walk1", "Unassigned", "./out")["id_results"] == "out/inverse_dynamics.sto"
    assert setup("s1_walk1", "w_ik.mot", "../elsewhere")["id_results"] is None
    sides_of = {b: opensim_files.body_side(b) for b in ("calcn_r", "toes_l", "r_foot", "hand_r", "femur_l", "ground")}
    assert sides_of == {"calcn_r": "right", "toes_l": "left", "r_foot": "right", "hand_r": None, "femur_l": None,
                        "ground": None}
    rows = "".join(f"{t:.3f}\t{k}\n" for k, t in enumerate(np.round(np.arange(6) / 60.0, 3)))
    mot = opensim_files.parse_storage("ik\ninDegrees=yes\nendheader\ntime\thip_flexion_r\n" + rows, "ik.mot")
    out = opensim_files.storage_outputs(mot, "c", 60.0, 6)
    assert out.frame.tolist() == [1, 2, 3, 4, 5, 6] and out.x.tolist() == [0, 1, 2, 3, 4, 5]
    bad = opensim_files.parse_storage("ik\nendheader\ntime\tq\n0.1\t1\n0.1\t2\n", "ik.mot")
    with pytest.raises(opensim_files.OpenSimFileError, match="not finite and increasing"):
        opensim_files.storage_outputs(bad, "c", 60.0, 6)


def test_opensim_inverse_dynamics_beside_a_walk_is_read_once_it_is_there_and_never_from_two_setups(tmp_path):
    """OpenSim's gait2354 folder as it ships (an ID setup, no results): the walk notes that its
    ID results are not found. Once they are written where the setup says, ingest reads the walk
    again (they are in its key) and keeps them as model outputs, moments in N m at the walk's
    frames; a second ID setup naming the same walk makes neither's results its reference, with a
    note naming both."""
    raw, derived = tmp_path / "raw", tmp_path / "d"
    shutil.copytree(shared_path("opensim-gait2354"), raw / "g")
    s = ingest.run(raw, derived)
    cap = pd.read_parquet(derived / "tables" / "captures" / "captures.parquet").set_index("trial")
    assert "ResultsInverseDynamics/inverse_dynamics.sto: its InverseDynamicsTool setup's results, not found" in \
        cap.loc["subject01_walk1", "warnings"]
    res = raw / "g" / "ResultsInverseDynamics"
    res.mkdir()
    t = np.arange(0.392, 1.61, 0.016)
    (res / "inverse_dynamics.sto").write_text(
        "Inverse Dynamics Generalized Forces\nversion=1\ninDegrees=no\nendheader\ntime\tknee_angle_r_moment\n"
        + "".join(f"{v:.6f}\t{10 * v:.6f}\n" for v in t))
    assert ingest.run(raw, derived)["written"] == 1
    mo = pd.concat(pd.read_parquet(p) for p in (derived / "tables" / "model_outputs").rglob("*.parquet"))
    knee = mo[mo.output == "opensim:knee_angle_r_moment"].sort_values("frame")
    assert len(knee) == 73 and (knee.unit == "N m").all() and (knee.kind == "moment").all()   # 0.4-1.6 s at 60 Hz
    np.testing.assert_allclose(knee.x, 10 * (knee.frame - 1) / 60.0, atol=1e-5)              # linear: exact
    setup = raw / "g" / "subject01_Setup_InverseDynamics.xml"
    shutil.copy(setup, raw / "g" / "subject01_walk1_Setup_InverseDynamics.xml")
    s = ingest.run(raw, derived)
    assert any("all name this walk" in n and "subject01_walk1_Setup_InverseDynamics.xml" in n for n in s["notes"]), s
    assert not list((derived / "tables" / "model_outputs").rglob("*.parquet"))     # its only outputs were those
