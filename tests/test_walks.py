"""Captured walks stabilized; any body shape by dynamic similarity; stairs (issue 7)."""
import numpy as np
import pytest

from pipeline.body import human
from pipeline.core import phantom
from pipeline.stages import synthesize


def test_every_captured_walk_of_the_sample_ends_stabilized(sample_db):
    from pipeline.store import catalog
    derived, _ = sample_db
    con = catalog.connect(derived)
    caps = con.execute("SELECT capture_id FROM captures WHERE kind = 'dynamic' AND status = 'ok' AND capture_id IN "
                       "(SELECT DISTINCT walk_id FROM joint_angles WHERE variant = 'as_measured')").df()
    walks = con.execute("SELECT * FROM walks WHERE body_kind = 'capture'").df().set_index("walk_id")
    assert len(caps) >= 1 and set(caps.capture_id) <= set(walks.index)
    for cid, w in walks.iterrows():
        # measured on the stair descent, its feet planted: 111 mm mean before, 0.58 after 3 iterations
        assert w.converged and w.final_mean_mm < 1.0 and w.initial_mean_mm > 20 * w.final_mean_mm, w
        # the feet planted (pipeline/core/planting.py): a rolling foot's centre of pressure is on the
        # edge it rolls about, so the margin there is the stabilizer's error (the ZMP a little
        # either side of the edge), not a margin inside
        assert w.feet_planted and w.plant_error_mm < 1e-3 and w.foot_slide_mm < 0.1, w
        assert w.min_margin_mm > -w.final_max_mm - 0.5, w
        log = con.execute("SELECT iteration, mean_mm FROM stabilization WHERE walk_id = ? AND variant = 'stabilized' ORDER BY iteration",
                          [cid]).df()
        assert log.mean_mm.iloc[0] == pytest.approx(w.initial_mean_mm) and log.mean_mm.iloc[-1] == pytest.approx(w.final_mean_mm)
        # the stabilized variant beside the measured one, frame for frame
        n = con.execute("SELECT count(*) FROM joint_angles a JOIN joint_angles s USING (walk_id, frame, joint, dof) "
                        "WHERE a.variant = 'as_measured' AND s.variant = 'stabilized' AND walk_id = ?", [cid]).fetchone()[0]
        assert n == w.samples * con.execute("SELECT count(DISTINCT joint || dof) FROM joint_angles WHERE walk_id = ? "
                                            "AND variant = 'stabilized'", [cid]).fetchone()[0]


def _walk(height, mass, sex, stairs=None):
    spec = synthesize.WalkSpec("generic", height_m=height, mass_kg=mass, sex=sex, stairs=stairs)
    model = human.build_model(phantom.phantom_body(height, mass, sex, subject_id=spec.label()))
    from pipeline.core import biped
    b = biped.of_human(model)
    return b, synthesize.synthesize(model, b, spec, "generic")


def _peaks(tables, b):
    loads = tables["joint_loads"]
    leg = float(b.leg_m.mean())
    mass = human.total_mass(b.model)
    out = {}
    for joint, dof, sign in (("knee", "flexion", -1), ("hip", "flexion", 1), ("ankle", "dorsiflexion", -1)):
        rows = loads[loads.joint.str.startswith(joint) & (loads.dof == dof)]
        out[joint] = float((sign * rows.torque_nm).max()) / (mass * 9.80665 * leg)
    return out


@pytest.fixture(scope="module")
def bodies():
    # the same walk for two bodies of one sex (de Leva's tables differ by sex)
    return {name: _walk(*args) for name, args in {"child": (1.20, 25.0, "M"), "adult": (1.90, 95.0, "M")}.items()}


def test_dynamic_similarity_of_a_child_and_an_adult(bodies):
    peaks = {}
    for name, (b, t) in bodies.items():
        w = t["walks"].iloc[0]
        assert w.converged and w.final_mean_mm < 1.0 and w.foot_slide_mm < 0.1 and w.min_margin_mm > 0
        peaks[name] = _peaks(t, b)
    # Froude scaling: every duration as sqrt(leg length)
    (bc, tc), (ba, ta) = bodies["child"], bodies["adult"]
    ratio = tc["walks"].swing_s.iloc[0] / ta["walks"].swing_s.iloc[0]
    assert ratio == pytest.approx(np.sqrt(bc.leg_m.mean() / ba.leg_m.mean()), rel=1e-6)
    # moments / (m g L) agree within 10 % (measured per kg of body: knee 0.1374 / 0.1362, hip
    # 0.0763 / 0.0770, ankle 0.0372 / 0.0378: within 2 %)
    for joint in ("knee", "hip", "ankle"):
        c, a = peaks["child"][joint], peaks["adult"][joint]
        assert abs(c - a) / a < 0.10, (joint, c, a)


def test_stairs_load_the_knee_more_than_level_ground(bodies):
    for name, height, mass, sex, rise in (("adult", 1.90, 95.0, "M", 0.16), ("child", 1.20, 25.0, "M", 0.16)):
        b, stair = _walk(height, mass, sex, stairs=(rise, 0.28, 6))
        w = stair["walks"].iloc[0]
        assert w.converged and w.final_mean_mm < 1.0 and w.foot_slide_mm < 0.1 and w.min_margin_mm > 0
        assert _peaks(stair, b)["knee"] > _peaks(bodies[name][1], bodies[name][0])["knee"]
        treads = stair["walks"].steps.iloc[0]
        assert treads >= 7


def test_a_stair_too_high_for_a_child_is_a_clear_error():
    with pytest.raises(ValueError, match="out of the leg's reach"):
        _walk(1.20, 25.0, "F", stairs=(0.30, 0.28, 6))



def test_a_captured_walk_retimed_and_restepped(sample_db):
    from pipeline import store
    from pipeline.core import biped, gait_events, retime
    derived, _ = sample_db
    cid, ds = "pycgm.subject01.Movement_trial", "pycgm"
    model = human.load_urdf(derived / "models" / "pycgm.subject01.urdf")
    opts = retime.StabilizeOptions(periods=(0.9, 1.3), step_lengths=(0.26,), steps=(8,))
    t = {name: store.read(derived, name, ds, cid) for name in ("joint_angles", "pelvis_pose", "gait_events")}
    out = retime.analyse(model, cid, 120.0, t["joint_angles"], t["pelvis_pose"], t["gait_events"], opts, "s")
    walks = out["walks"].set_index("variant")
    assert set(walks.index) == {"stabilized", "period_0.9s", "period_1.3s", "step_0.26m", "steps_8"}
    assert walks.loc["steps_8", "steps"] >= 8 and walks.loc["steps_8", "samples"] > 2 * walks.loc["stabilized", "samples"]
    assert walks.converged.all() and (walks.final_mean_mm < 1.0).all() and (walks.foot_slide_mm < 0.1).all()
    for period in (0.9, 1.3):       # every whole cycle lasts the period asked, to one sample
        assert abs(walks.loc[f"period_{period:g}s", "cycle_s"] - period) <= 1 / 120
    # the stretched walk's steps, measured again on its stabilized configurations
    b = biped.of_human(model)
    q = out["joint_angles"][out["joint_angles"].variant == "step_0.26m"]
    pose = out["pelvis_pose"][out["pelvis_pose"].variant == "step_0.26m"]
    _, Q = gait_events.configurations_from_tables(model, q, pose)
    frames = pose.frame.to_numpy()
    down, _ = retime.feet_down(t["gait_events"], frames)
    # measured at each strike, where a planted foot is on its heel edge (the footprint is where
    # the foot lies flat): 0.266 m
    assert retime.step_length(b, Q, down)[0] == pytest.approx(0.26, abs=0.01)


def test_rerunning_every_stage_rewrites_nothing(sample_db, tmp_path):
    import shutil

    from pipeline.core import inverse_dynamics
    from pipeline.stages import dynamics, gait, kinematics, retarget, stabilize
    derived, _ = sample_db
    work = tmp_path / "derived"
    shutil.copytree(derived, work)
    from conftest import SAMPLE_LOADS
    for run in (kinematics.run, gait.run, lambda d: dynamics.run(d, inverse_dynamics.DynamicsOptions(loads=SAMPLE_LOADS)),
                stabilize.run):
        assert run(work)["written"] == 0, run
    assert synthesize.run(work, synthesize.default_specs(work))["written"] == 0
    assert retarget.run(work)["written"] == 0


def test_a_child_with_a_school_bag():
    from pipeline.body import loads
    spec = synthesize.WalkSpec("generic", height_m=1.20, mass_kg=25.0, sex="F", load="back=3kg")
    model, b, kind, _ = synthesize.body(None, spec)
    assert human.total_mass(model) == pytest.approx(28.0)
    bag = synthesize.synthesize(model, b, spec, kind)
    w = bag["walks"].iloc[0]
    assert w.converged and w.final_mean_mm < 1.0 and w.foot_slide_mm < 0.1 and w.body_mass_kg == pytest.approx(25.0)
    plain_spec = synthesize.WalkSpec("generic", height_m=1.20, mass_kg=25.0, sex="F")
    m0, b0, _, _ = synthesize.body(None, plain_spec)
    plain = synthesize.synthesize(m0, b0, plain_spec, kind)
    knee = lambda t: float(-t["joint_loads"].query("joint.str.startswith('knee') and dof == 'flexion'", engine="python")
                           .torque_nm_per_kg.min())  # noqa: E731 - peak extension, per kg of body
    # measured: 0.80 -> 1.10 N m/kg
    assert knee(bag) > 1.1 * knee(plain)
    assert loads.parse("back=3kg").name in spec.id()


def test_a_captured_walk_for_a_child_and_a_tall_adult(sample_db, tmp_path):
    """The shipped stair descent carried over by dynamic similarity to 1.2 m / 25 kg and
    1.9 m / 95 kg (its subject scaled), then stabilized."""
    import shutil
    derived, _ = sample_db
    work = tmp_path / "derived"
    shutil.copytree(derived, work)
    specs = [synthesize.WalkSpec("generic", height_m=h, mass_kg=m, from_capture="pycgm.subject01.Movement_trial")
             for h, m in ((1.20, 25.0), (1.90, 95.0))]
    s = synthesize.run(work, specs)
    assert s["ok"] == 2, s
    import pandas as pd
    peaks = []
    for spec in specs:
        w = pd.read_parquet(next((work / "tables" / "walks").rglob(f"{spec.id()}.parquet"))).iloc[0]
        assert w.converged and w.final_mean_mm < 1.0 and w.foot_slide_mm < 0.1 and w.feet_planted
        # the ZMP on the edge a planted foot rolls about (see the captured walk's test); the
        # legs reach all but a few samples of their footprints (plant_error_mm says so):
        # measured, the tall adult's last 4 samples of 211, 7.6-34.7 mm short, its right hip's
        # internal rotation at its bound (60 deg: the model's 45 and 15 of slack), the child's
        # none (at fit version 12, the lumbar joint on de Leva's landmark line: the child's 2
        # samples, 24.7 mm, a hip at its rotation limit; the tall adult's 3, 22.5 mm)
        assert w.min_margin_mm > -w.final_max_mm - 0.5 and w.plant_error_mm < 40.0
        loads = pd.read_parquet(next((work / "tables" / "joint_loads").rglob(f"{spec.id()}.parquet")))
        leg = 0.5 * spec.height_m      # both bodies are the subject scaled: any length will do
        peaks.append({j: float((sign * loads[loads.joint.str.startswith(j) & (loads.dof == d)].torque_nm).max())
                      / (spec.mass_kg * 9.80665 * leg)
                      for j, d, sign in (("knee", "flexion", -1), ("hip", "flexion", 1), ("ankle", "dorsiflexion", -1))})
    for j in peaks[0]:
        assert abs(peaks[0][j] - peaks[1][j]) / peaks[1][j] < 0.10, (j, peaks)


def test_each_iterations_zmp_is_kept_and_matches_the_log(sample_db):
    from pipeline.store import catalog
    derived, _ = sample_db
    con = catalog.connect(derived)
    for wid, variant in con.execute("SELECT walk_id, variant FROM walks").fetchall():
        z = con.execute("SELECT frame, source, x_m, y_m FROM zmp WHERE walk_id = ? AND variant = ? ORDER BY frame",
                        [wid, variant]).df()
        log = con.execute("SELECT iteration, mean_mm FROM stabilization WHERE walk_id = ? AND variant = ? ORDER BY "
                          "iteration", [wid, variant]).df()
        target = z[z.source == "target"][["x_m", "y_m"]].to_numpy()
        for it, mean in zip(log.iteration[1:], log.mean_mm[1:]):
            src = "model" if it == log.iteration.max() else f"iteration_{it}"
            p = z[z.source == src][["x_m", "y_m"]].to_numpy()
            assert 1e3 * np.linalg.norm(target - p, axis=1)[1:-1].mean() == pytest.approx(mean, rel=1e-6), (wid, it)
