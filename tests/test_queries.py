"""The named example queries (schema/queries/) against the sample, each checked against the
tables read directly (pandas over the Parquet files), and the command line that runs them."""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import ROOT

from pipeline.store import queries


def _table(derived, name):
    return pd.concat([pd.read_parquet(p) for p in (derived / "tables" / name).rglob("*.parquet")], ignore_index=True)


def _run(derived, name):
    from pipeline.store import catalog
    con = catalog.connect(derived)
    try:
        return con.execute(queries.text(name)).df()
    finally:
        con.close()


def test_every_named_query_answers_on_the_sample(sample_db):
    derived, _ = sample_db
    assert set(queries.names()) >= {"peak_knee_moment", "speed_vs_stride", "bag_loads", "zmp_stabilization",
                                    "h7_retarget_quality"}
    for name in queries.names():
        assert queries.description(name), name
        assert len(_run(derived, name)) > 0, name


def test_peak_knee_moment_is_the_largest_in_the_table(sample_db):
    derived, _ = sample_db
    out = _run(derived, "peak_knee_moment").set_index("side")
    loads = _table(derived, "joint_loads")
    for side, joint in (("left", "knee_l"), ("right", "knee_r")):
        k = loads[(loads.variant == "as_measured") & (loads.joint == joint) & (loads.dof == "flexion") & loads.known]
        assert out.loc[side, "peak_flexion_nm_per_kg"] == pytest.approx(k.torque_nm_per_kg.max(), abs=5e-4)
        assert out.loc[side, "peak_extension_nm_per_kg"] == pytest.approx(-k.torque_nm_per_kg.min(), abs=5e-4)
        assert out.loc[side, "peak_extension_nm_per_kg"] > 0.5       # a stair descent loads the knee extensors


def test_speed_vs_stride_means_the_cycles(sample_db):
    derived, _ = sample_db
    out = _run(derived, "speed_vs_stride")
    cycles = _table(derived, "gait_cycles")
    for r in out.itertuples():
        c = cycles[cycles.capture_id.str.endswith(r.trial) & (cycles.side == r.side)]
        assert r.cycles == len(c)
        assert r.speed_m_s == pytest.approx(c.speed_m_s.mean(), abs=5e-4)
        assert r.stride_length_m == pytest.approx(c.stride_length_m.mean(), abs=5e-4)


def test_a_10kg_bag_loads_the_hips_and_knees_more(sample_db):
    derived, _ = sample_db
    out = _run(derived, "bag_loads")
    assert set(out["load"]) == {"load_back_10kg"}
    loads = _table(derived, "joint_loads")
    hip = out[(out.joint == "hip_l") & (out.dof == "flexion")].iloc[0]
    k = loads[(loads.joint == "hip_l") & (loads.dof == "flexion") & loads.known]
    assert hip.peak_nm_loaded == pytest.approx(k[k.variant == "load_back_10kg"].torque_nm.abs().max(), abs=0.05)
    assert hip.ratio == pytest.approx(hip.peak_nm_loaded / hip.peak_nm, abs=2e-3)
    sagittal = out[out.dof.isin(["flexion", "dorsiflexion"])]
    assert (sagittal.ratio > 1.0).mean() >= 0.5, sagittal       # most sagittal peaks rise with 10 kg on the back


def test_zmp_and_retarget_queries_are_what_the_per_frame_tables_say(sample_db):
    """zmp_stabilization's figures recomputed from the zmp table, not from the walks row it
    reads: the distance (mm) between the model's ZMP and the target over the control points
    (every sample but the first and last), in the walk's variant (after) and in its initial
    variant (before). h7_retarget_quality's correlations recomputed from robot_trajectories and
    the human's joint_angles read at each robot sample's human_frame (linear), with the signs of
    schema/robots/h7_mapping.toml's [sagittal] table, the lower of the two sides."""
    import tomllib

    from pipeline.body import robots
    derived, _ = sample_db
    zmp = _table(derived, "zmp")

    def error_mm(walk_id, variant):
        z = zmp[(zmp.walk_id == walk_id) & (zmp.variant == variant)]
        m, t = (z[z.source == s].set_index("frame").sort_index() for s in ("model", "target"))
        d = 1e3 * np.hypot(m.x_m - t.x_m, m.y_m - t.y_m).to_numpy()[1:-1]
        return d.mean(), d.max()

    out = _run(derived, "zmp_stabilization")
    assert len(out) >= 5
    for r in out.itertuples():
        before = "initial" if r.variant == "stabilized" else f"{r.variant}_initial"
        (after_mean, after_max), (before_mean, before_max) = error_mm(r.walk_id, r.variant), error_mm(r.walk_id, before)
        assert r.after_mean_mm == pytest.approx(after_mean, abs=5e-4) and r.after_max_mm == pytest.approx(after_max, abs=5e-3)
        assert r.before_mean_mm == pytest.approx(before_mean, abs=5e-3) and r.before_max_mm == pytest.approx(before_max, abs=0.05)
        assert r.after_mean_mm < r.before_mean_mm

    sagittal = tomllib.loads((robots.ROBOTS / "h7_mapping.toml").read_text())["sagittal"]
    dof = {"hip": "flexion", "knee": "flexion", "ankle": "dorsiflexion"}
    robot, human = _table(derived, "robot_trajectories"), _table(derived, "joint_angles")
    out = _run(derived, "h7_retarget_quality").set_index("walk_id")
    assert len(out) >= 2
    for walk_id, r in out.iterrows():
        for curve, (robot_joint, human_dof, sign) in sagittal.items():
            corrs = []
            for s in "lr":
                rj = robot[(robot.walk_id == walk_id) & (robot.variant == "h7")
                           & (robot.joint == robot_joint.format(s=s))].sort_values("frame")
                h = human[(human.walk_id == walk_id) & (human.variant == "stabilized")
                          & (human.joint + "_" + human.dof == human_dof.format(s=s))].sort_values("frame")
                assert (h.dof == dof[curve]).all() and len(h) and len(rj)
                corrs.append(np.corrcoef(rj.angle_rad, sign * np.interp(rj.human_frame, h.frame, h.angle_rad))[0, 1])
            assert r[f"corr_{curve}"] == pytest.approx(min(corrs), abs=5e-4), (walk_id, curve)


def test_the_command_line_runs_a_named_query(sample_db, tmp_path):
    derived, _ = sample_db
    cmd = [sys.executable, "-m", "pipeline", "sql", "--derived", str(derived)]
    out = subprocess.run(cmd + ["--query", "speed_vs_stride", "--format", "csv"], capture_output=True, text=True,
                         cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0].startswith("dataset,subject_id,trial,side,cycles,speed_m_s")
    listed = subprocess.run(cmd + ["--queries"], capture_output=True, text=True, cwd=ROOT)
    assert "bag_loads:" in listed.stdout
    bad = subprocess.run(cmd + ["--query", "no_such"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "no query 'no_such'" in bad.stderr


def _with_verdicts(derived, sql: str, stage: str):
    """(the rows of sql, capture_quality's rows of stage) of DERIVED's database."""
    from pipeline.store import catalog
    con = catalog.connect(derived)
    try:
        return con.execute(sql).df(), con.execute("SELECT capture_id, status, reasons FROM capture_quality "
                                                  "WHERE stage = ?", [stage]).df()
    finally:
        con.close()


def test_a_bad_robot_retarget_leaves_the_robot_tables_not_the_human_ones(sample_db, tmp_path):
    """capture_quality's retarget row is recomputed from retarget_quality by hand (a foot
    sliding over 5 mm, a joint over its speed limit, slowed over 1.5 x sqrt(k), a ZMP outside
    the feet, a plan needing more than a joint's effort limit): the sample's H7 retarget, the
    stair descent, fails two (a knee 1.05 x its speed limit at the slowing's bound, its plan
    over an effort limit; docs/methods/retarget.md) and does not slide. On a copy within those limits
    it is ok; sliding its feet 12 mm, the capture is implausible at retarget only, and named
    queries keep its human tables and leave its robot tables out."""
    import shutil

    import pyarrow.parquet as pq

    from pipeline import report
    from pipeline.store import catalog, quality, queries
    derived, _ = sample_db

    def judged(d):
        rq, cq = _with_verdicts(d, "SELECT r.walk_id, time_scale, scale, r.foot_slide_mm, max_velocity_ratio, "
                                   "r.min_margin_mm, s.planned_torque_ratio FROM retarget_quality r JOIN simulation s ON "
                                   "s.walk_id = r.walk_id AND s.variant = r.variant AND s.trajectory = 'after' "
                                   "WHERE r.walk_id IN (SELECT capture_id FROM captures)", "retarget")
        bad = set(rq[(rq.time_scale / rq.scale ** 0.5 > 1.5) | (rq.foot_slide_mm > 5) | (rq.max_velocity_ratio > 1)
                     | (rq.min_margin_mm < 0) | (rq.planned_torque_ratio > 1)].walk_id)
        return rq, cq, bad

    rq, cq, bad = judged(derived)
    assert len(rq) == 1 and bad == {"pycgm.subject01.Movement_trial"} and set(cq.status) == {"implausible"}
    assert "speed limit" in cq.reasons.iloc[0] and "slides" not in cq.reasons.iloc[0], cq.reasons.iloc[0]
    work = Path(shutil.copytree(derived, tmp_path / "d"))
    rq_path = next((work / "tables" / "retarget_quality").rglob("pycgm.subject01.Movement_trial.h7.parquet"))
    sim_path = next((work / "tables" / "simulation").rglob("pycgm.subject01.Movement_trial.h7.parquet"))

    def rewrite(path, **columns):
        t = pq.read_table(path).to_pandas()
        for name, value in columns.items():
            t.loc[t.trajectory == "after" if "trajectory" in t else slice(None), name] = value
        pq.write_table(pq.read_table(path).from_pandas(t, preserve_index=False), path)
    rewrite(rq_path, max_velocity_ratio=0.9)
    rewrite(sim_path, planned_torque_ratio=0.9)
    quality.refresh(work)
    _, cq, bad = judged(work)
    assert bad == set() and set(cq.status) == {"ok"}, cq
    rewrite(rq_path, foot_slide_mm=12.0)
    quality.refresh(work)
    _, cq, bad = judged(work)
    assert bad == {"pycgm.subject01.Movement_trial"}
    assert set(cq[cq.status == "implausible"].capture_id) == bad and "a foot slides 12.0 mm" in cq.reasons.iloc[0]
    # the robot walk's page shows its own variant's reasons, another robot variant's none
    con = catalog.connect(work)
    own, other = (report.walk_banner(con, "pycgm.subject01.Movement_trial", v, "robot") for v in ("h7", "h7_load_back_10kg"))
    con.close()
    assert "a foot slides 12.0 mm" in own and other == ""
    # a plan that needs more torque than a joint has (the replay's inverse dynamics along it)
    rewrite(sim_path, planned_torque_ratio=1.7)
    quality.refresh(work)
    _, cq, bad = judged(work)
    assert bad == {"pycgm.subject01.Movement_trial"} and "its plan needs 1.70 x" in cq.reasons.iloc[0]
    # a plan retargeted again since its replay: its torque is not known, and the verdict says so
    plan_path = next((work / "tables" / "robot_trajectories").rglob("pycgm.subject01.Movement_trial.h7.parquet"))
    t = pq.read_table(plan_path).to_pandas()
    t.loc[0, "angle_rad"] += 1e-3
    pq.write_table(pq.read_table(plan_path).from_pandas(t, preserve_index=False), plan_path)
    quality.refresh(work)
    _, cq, _ = judged(work)
    assert "its plan is not replayed as it is now (run gaitware simulate)" in cq.reasons.iloc[0]
    path = work / "tables" / "capture_quality" / "capture_quality.parquet"
    t = pq.read_table(path).to_pandas()
    t.loc[t.stage != "retarget", ["status", "reasons"]] = ["ok", None]
    pq.write_table(pq.read_table(path).from_pandas(t, preserve_index=False), path)
    con = catalog.connect(work)
    queries.plausible_only(con)
    human = con.execute("SELECT count(*) FROM joint_angles WHERE walk_id = 'pycgm.subject01.Movement_trial'").fetchone()[0]
    robot = con.execute("SELECT count(*) FROM robot_trajectories WHERE walk_id = 'pycgm.subject01.Movement_trial'").fetchone()[0]
    ok = quality.summary(con).set_index("capture_id").status.to_dict()
    banner = report.quality_banner(con, "pycgm.subject01.Movement_trial")
    con.close()
    assert human > 1000 and robot == 0 and ok["pycgm.subject01.Movement_trial"] == "ok" and banner == ""
    # a comparison of the capture's own walks keeps it (its robot's verdict is not the capture's)
    cap = "capture=pycgm.subject01.Movement_trial"
    page = report.compare(work, tmp_path / "r", cap, cap + ",variant=load_back_10kg").read_text()
    assert "Left out as implausible" not in page


def test_a_stabilized_walk_balanced_by_a_far_moved_pelvis_is_implausible_there(sample_db, tmp_path):
    """capture_quality's stabilize row is recomputed from walks by hand (a planted foot moved over
    5 mm, a pelvis moved over 50 mm, in any of a capture's stabilized variants): the sample's
    walks pass (the trunk within 15 deg); on a copy whose pelvis moved 80 mm, the walk is implausible at
    stabilize, the walk's page says so, and the capture's own verdict does not take it in."""
    import shutil

    import pyarrow.parquet as pq

    from pipeline import report
    from pipeline.store import catalog, quality
    derived, _ = sample_db
    cid = "pycgm.subject01.Movement_trial"

    def judged(d):
        w, cq = _with_verdicts(d, "SELECT walk_id, variant, foot_slide_mm, pelvis_shift_mm, trunk_turn_deg FROM walks "
                                  "WHERE body_kind = 'capture'", "stabilize")
        return w, cq, set(w[(w.foot_slide_mm > 5) | (w.pelvis_shift_mm > 50)].walk_id)

    w, cq, bad = judged(derived)
    assert len(w) >= 1 and bad == set() and set(cq.status) == {"ok"}
    assert w.trunk_turn_deg.max() <= 15.0 + 1e-9
    work = Path(shutil.copytree(derived, tmp_path / "d"))
    path = next((work / "tables" / "walks").rglob(f"{cid}.stabilize.parquet"))
    t = pq.read_table(path).to_pandas()
    t.loc[t.variant == "stabilized", "pelvis_shift_mm"] = 80.0
    pq.write_table(pq.read_table(path).from_pandas(t, preserve_index=False), path)
    quality.refresh(work)
    _, cq, bad = judged(work)
    assert bad == {cid} and set(cq[cq.status == "implausible"].capture_id) == bad
    assert "stabilized: the pelvis moved 80 mm to balance it (limit 50)" in cq.reasons.iloc[0]
    con = catalog.connect(work)
    own = quality.summary(con).set_index("capture_id").reasons.to_dict()      # the capture's own stages' verdict
    banner = report.walk_banner(con, cid, "stabilized", "capture")
    loaded = report.walk_banner(con, cid, "load_back_10kg", "capture")       # another variant's: its own verdict
    con.close()
    assert loaded == ""
    assert "stabilize" not in str(own[cid]) and "pelvis" not in str(own[cid])
    assert "the pelvis moved 80 mm" in banner and "stabilize: implausible" in banner


def test_the_stair_descent_is_flagged_where_its_rigid_model_gives_way(sample_db):
    """The shipped stair descent: its markers are not rigid against its static (Vicon's own
    shank, LFEO-LTIO in the files, is 401 mm standing and changes by several centimetres on the
    stairs), so the rigid model's ankle spends the walk against its range. capture_quality says so
    at kinematics, and its share is recomputed here by hand: joint_angles read with pandas, the
    range read from the subject's URDF through Pinocchio, 1 deg of margin."""
    from pipeline.body import human
    from pipeline.io.c3dfile import read_c3d
    derived, _ = sample_db
    cid = "pycgm.subject01.Movement_trial"

    def shank_mm(name):
        f = read_c3d(ROOT / "raw" / "pycgm" / "subject01" / name)
        a, b = (f.points[:, f.point_labels.index(lab)] for lab in ("LFEO", "LTIO"))
        return np.linalg.norm(a - b, axis=1)
    standing, walking = np.nanmedian(shank_mm("Static_trial.c3d")), shank_mm("Movement_trial.c3d")
    assert np.nanmax(np.abs(walking - standing)) > 50.0          # not rigid against its static

    sub = _table(derived, "subjects").set_index("subject_id").loc["pycgm.subject01"]
    model = human.load_urdf(derived / sub.model_path)
    ja = _table(derived, "joint_angles")
    ja = ja[(ja.walk_id == cid) & (ja.variant == "as_measured") & ja.valid & (ja.joint != "pelvis") & (ja.dof != "progression")]
    margin, share = np.radians(1.0), {}
    for (joint, dof), g in ja.groupby(["joint", "dof"]):
        j = model.getJointId(f"{joint}_{dof}")
        lo, hi = model.lowerPositionLimit[model.idx_qs[j]], model.upperPositionLimit[model.idx_qs[j]]
        share[f"{joint} {dof}"] = float(np.mean((g.angle_rad <= lo + margin) | (g.angle_rad >= hi - margin)))
    worst = max(share, key=share.get)
    cq = _table(derived, "capture_quality").set_index(["capture_id", "stage"]).loc[(cid, "kinematics")]
    assert cq.status == "implausible" and share[worst] > 0.20
    assert cq.reasons == f"{worst} on the end of its range in {100 * share[worst]:.0f} % of the walk (limit 20 %)"
