"""Walks replayed in MuJoCo (issue 11): the generated model against Pinocchio's, a standing
phantom whose centre of pressure is known, a lean that must fall, the paper's H7 walk as planned
and before stabilization, every sample walk recorded, and the same numbers twice."""
import numpy as np
import pandas as pd
import pytest

from pipeline import store
from pipeline.body import sides
from pipeline.core import biped as bp
from pipeline.sim import mjcf, physics
from pipeline.stages import simulate
from pipeline.store import catalog

PAPER = "h7-4steps-default-dt50ms-paper"


def _walk(derived, walk_id=PAPER, variant="stabilized"):
    row = next(r for r in store.walks(derived) if r["walk_id"] == walk_id and r["variant"] == variant)
    return simulate.walk(derived, row)


def _standing(b, lean_m=0.0, n=40, dt=0.05):
    """The robot standing still on both feet (knees bent as in planned walks), its base
    ``lean_m`` ahead of the ankles: (t, Q, down)."""
    base = np.tile([0.0, 0.0, 0.0], (n, 1))
    q0 = np.tile(b.stand, (n, 1))
    knee = np.radians(b.knee_deg)
    base[:, 2] = b.stand[2] - (b.thigh_m + b.shank_m) * (1 - np.cos(knee / 2))
    base[:, 0] = lean_m
    feet = {s: np.tile(np.eye(4), (n, 1, 1)) for s in sides.LETTERS}
    for s in sides.LETTERS:
        feet[s][:, :2, 3] = b.step_at_stand[s]
    R = np.tile(b.base_R, (n, 1, 1))
    Q, sol = bp.configurations_on_feet(b, base, R, feet, q0)
    assert np.abs(sol.error).max() < 1e-4
    return dt * np.arange(n), Q, {s: np.ones(n, bool) for s in sides.LETTERS}


def test_the_mujoco_model_is_the_pinocchio_model(h7, sample_db):
    """Mass, centre of mass and joint limits agree at a random configuration, for H7 and the
    fitted digital human; the sole boxes lie flat on the floor standing."""
    import mujoco
    import pinocchio as pin

    from pipeline.body import human
    derived, _ = sample_db
    hb = bp.of_human(human.load_urdf(derived / "models" / "pycgm.subject01.urdf"))
    pin.seed(0)
    for b in (h7, hb):
        pm = b.model
        mass = human.total_mass(pm)
        mm = mujoco.MjModel.from_xml_string(mjcf.mjcf(b, mass))
        # a digital human's massless intermediate bodies (hip, ankle) get 0.1 g each in MuJoCo
        assert mm.body_mass.sum() == pytest.approx(mass, abs=5e-3)
        q = pin.randomConfiguration(pm, np.maximum(pm.lowerPositionLimit, -3), np.minimum(pm.upperPositionLimit, 3))
        d = mujoco.MjData(mm)
        d.qpos[:] = physics.mujoco_qpos(q)
        mujoco.mj_kinematics(mm, d)
        mujoco.mj_comPos(mm, d)
        assert d.subtree_com[0] == pytest.approx(pin.centerOfMass(pm, pm.createData(), q), abs=1e-5)
        for j in range(2, pm.njoints):
            jid = mm.joint(pm.names[j]).id
            assert mm.jnt_qposadr[jid] == pm.joints[j].idx_q
            assert mm.jnt_range[jid] == pytest.approx([pm.lowerPositionLimit[pm.joints[j].idx_q],
                                                       pm.upperPositionLimit[pm.joints[j].idx_q]])
        grid = mjcf.sole_grid(b, b.stand[None])
        for s in sides.LETTERS:
            assert np.abs(grid[s][..., 2]).max() < 1e-9


def test_standing_still_its_centre_of_pressure_is_under_its_centre_of_mass(h7):
    """Static equilibrium (a phantom with a known answer): the CoP is the CoM's ground
    projection, nothing slips or falls."""
    import pinocchio as pin
    t, Q, down = _standing(h7)
    com = pin.centerOfMass(h7.model, h7.model.createData(), Q[0])
    sim = physics.simulate(h7, 55.6, t, Q, down, np.tile(com[:2], (len(t), 1)))
    s = sim.summary
    assert not s["fell"] and s["foot_slip_mm"] < 0.5
    settled = sim.cop[5:]
    assert np.abs(settled - com[:2]).max() < 0.002, np.abs(settled - com[:2]).max()
    assert s["cop_rms_mm"] < 2.0 and np.nanmean(sim.load[5:]) == pytest.approx(1.0, abs=0.01)


def test_a_body_leaning_past_its_toes_falls_and_that_is_a_result(h7):
    t, Q, down = _standing(h7, lean_m=0.25)
    sim = physics.simulate(h7, 55.6, t, Q, down, np.zeros((len(t), 2)))
    assert sim.summary["fell"] and 0 < sim.summary["time_to_fall_s"] < t[-1]
    assert np.isnan(sim.base[-1]).all()          # nothing scored after the fall


def test_the_papers_walk_walks_and_stabilization_is_what_keeps_its_cop_on_plan(sample_db):
    """Kagami & Kuffner's H7 scenario, as planned: its 4 steps without falling, the simulated
    CoP within 20 mm RMS of the planned ZMP (measured 6.9 mm); the same walk before
    stabilization strays further (measured 30.7 mm)."""
    derived, _ = sample_db
    con = catalog.connect(derived)
    r = con.execute("SELECT * FROM simulation WHERE walk_id = ? ORDER BY trajectory", [PAPER]).df() \
        .set_index("trajectory")
    after, before = r.loc["after"], r.loc["before"]
    assert not after.fell and after.cop_rms_mm < 20.0, after
    assert after.foot_slip_mm < 5.0 and after.distance_m == pytest.approx(after.planned_distance_m, rel=0.05)
    assert after.peak_torque_ratio < 1.0 and after.saturated_pct == 0.0
    assert before.cop_rms_mm > after.cop_rms_mm + 10.0, (before.cop_rms_mm, after.cop_rms_mm)
    assert after.physics_hz >= 1000 and after.friction == mjcf.FRICTION
    frames = con.execute("SELECT count(*), count(cop_x_m) FROM simulation_frames WHERE walk_id = ? "
                         "AND trajectory = 'after'", [PAPER]).fetchone()
    samples = con.execute("SELECT samples FROM walks WHERE walk_id = ?", [PAPER]).fetchone()[0]
    assert frames[0] == samples and frames[1] == after.cop_frames == samples


def test_the_shipped_capture_planted_and_stabilized_walks_to_its_end(sample_db):
    """Issue 28: the shipped stair descent, its feet planted (pipeline/core/planting.py) and its
    trunk compensated, walks to its end in MuJoCo, open loop (measured: 1.64 s of 1.64, slip
    18 mm); as measured it falls or its feet slide over 10 times as far, and its CoP is over 10
    mm further off the model's ZMP (measured: a sole tipping at 1.58 s after sliding 908 mm, CoP
    73.5 mm RMS against 60.4). Which of the two, and how far it slides first, is a knife edge
    (so either passes):
    the same walk fell at 1.25 s after 135 mm with this IK but for its step floor
    (ik.STEP_FLOOR), at 1.53 s after 536 mm at kinematics version 17, ended standing after 785 mm
    at fit version 13, and fell at 1.58 s after 459 mm at fit version 12. A walk that ends in mid
    stride is replayed to its end, not held there."""
    derived, _ = sample_db
    con = catalog.connect(derived)
    r = con.execute("SELECT * FROM simulation WHERE walk_id = 'pycgm.subject01.Movement_trial' AND variant = "
                    "'stabilized' ORDER BY trajectory").df().set_index("trajectory")
    w = con.execute("SELECT * FROM walks WHERE walk_id = 'pycgm.subject01.Movement_trial' AND variant = "
                    "'stabilized'").df().iloc[0]
    after, before = r.loc["after"], r.loc["before"]
    assert w.feet_planted and w.compensation in ("trunk", "trunk+base") and w.converged
    assert not after.fell and after.simulated_s == pytest.approx(after.duration_s, abs=2 * mjcf.TIMESTEP_S), after
    assert pd.isna(after.fall_cause) and after.foot_slip_mm < before.foot_slip_mm
    assert (before.fell or before.foot_slip_mm > 10 * after.foot_slip_mm) and before.cop_rms_mm > after.cop_rms_mm + 10, before
    assert not before.fell or (pd.notna(before.fall_cause) and before.fall_cause != 'unknown'), before


def test_a_walk_replayed_before_stabilization_on_demand_is_the_one_simulate_before_stores(sample_db):
    """Issue 27: the run replays the "before" trajectory only with --before; the report replays
    it for the page it draws (simulate.before_replay). Both are the same deterministic replay:
    every column equal but the wall-clock ones."""
    derived, _ = sample_db
    con = catalog.connect(derived)
    for wid, variant in ((PAPER, "stabilized"), ("pycgm.subject01.Movement_trial", "h7")):
        row = next(r for r in store.walks(derived) if r["walk_id"] == wid and r["variant"] == variant)
        summary, frames = simulate.before_replay(derived, row)
        stored = con.execute("SELECT * FROM simulation WHERE walk_id = ? AND variant = ? AND trajectory = 'before'",
                             [wid, variant]).df().iloc[0]
        for k, v in summary.items():
            if k not in ("wall_s", "realtime_x"):
                assert v == stored[k] or (pd.isna(v) and pd.isna(stored[k])), (wid, k, v, stored[k])
        kept = con.execute("SELECT * FROM simulation_frames WHERE walk_id = ? AND variant = ? AND trajectory = 'before' "
                           "ORDER BY frame", [wid, variant]).df()
        pd.testing.assert_frame_equal(frames[kept.columns].reset_index(drop=True), kept, check_dtype=False)


def test_every_walk_of_the_sample_is_simulated_and_recorded(sample_db):
    derived, _ = sample_db
    con = catalog.connect(derived)
    assert con.execute("SELECT count(*) FROM stage_failures WHERE stage = 'simulate'").fetchone()[0] == 0
    missing = con.execute("SELECT w.walk_id, w.variant FROM walks w ANTI JOIN simulation s "
                          "ON s.walk_id = w.walk_id AND s.variant = w.variant AND s.trajectory = 'after'").fetchall()
    assert missing == []
    # every robot walk (retargets too) is replayed before its stabilization as well
    before = con.execute("SELECT count(*) FROM walks w JOIN simulation s USING (walk_id, variant) "
                         "WHERE w.body_kind = 'robot' AND trajectory = 'before'").fetchone()[0]
    assert before == con.execute("SELECT count(*) FROM walks WHERE body_kind = 'robot'").fetchone()[0]
    sims = con.execute("SELECT * FROM simulation").df()
    assert sims.fell.notna().all()
    assert (sims.fell == sims.time_to_fall_s.notna()).all()
    assert (sims.simulated_s <= sims.duration_s + physics.HOLD_S + mjcf.TIMESTEP_S).all()


def test_cop_figures_are_what_simulation_frames_say(sample_db):
    """simulation's CoP figures recomputed by SQL from the frames it stored beside them (the
    simulated CoP and the planned ZMP at every sample)."""
    derived, _ = sample_db
    con = catalog.connect(derived)
    got = con.execute("""
        SELECT s.walk_id, s.variant, s.trajectory, s.cop_rms_mm, s.cop_max_mm, s.cop_frames, f.rms, f.worst, f.n
        FROM simulation s JOIN (
            SELECT walk_id, variant, trajectory,
                   1e3 * sqrt(avg(power(cop_x_m - planned_x_m, 2) + power(cop_y_m - planned_y_m, 2))) AS rms,
                   1e3 * max(sqrt(power(cop_x_m - planned_x_m, 2) + power(cop_y_m - planned_y_m, 2))) AS worst,
                   count(cop_x_m) AS n
            FROM simulation_frames GROUP BY ALL) f USING (walk_id, variant, trajectory)""").df()
    assert len(got) == con.execute("SELECT count(*) FROM simulation").fetchone()[0] >= 5
    assert (got.cop_frames == got.n).all()
    assert np.allclose(got.cop_rms_mm, got.rms, rtol=1e-9) and np.allclose(got.cop_max_mm, got.worst, rtol=1e-9)


def test_torque_figures_are_what_simulation_frames_say(sample_db):
    """simulation's saturated_pct and peak_torque_ratio recomputed by SQL from the steps and
    torque ratios it stored per sample; a digital human (no effort limits) has neither."""
    derived, _ = sample_db
    con = catalog.connect(derived)
    got = con.execute("""
        SELECT s.walk_id, s.variant, s.trajectory, s.body_kind, s.saturated_pct, s.peak_torque_ratio, s.simulated_s,
               s.physics_hz, f.steps, 100.0 * f.sat / f.steps AS pct, f.ratio
        FROM simulation s JOIN (
            SELECT walk_id, variant, trajectory, sum(physics_steps) AS steps, sum(saturated_steps) AS sat,
                   max(torque_ratio_max) AS ratio
            FROM simulation_frames GROUP BY ALL) f USING (walk_id, variant, trajectory)""").df()
    con.close()
    robot, person = got[got.body_kind == "robot"], got[got.body_kind != "robot"]     # a capture's or a subject's body
    assert len(got) >= 5 and len(robot) and len(person)
    assert np.allclose(got.steps, got.simulated_s * got.physics_hz, atol=0.5)
    assert np.allclose(got.saturated_pct, got.pct, rtol=1e-12)
    assert np.allclose(robot.peak_torque_ratio, robot.ratio, rtol=1e-12) and (robot.ratio > 0.1).all()
    assert person.peak_torque_ratio.isna().all() and person.ratio.isna().all()


def test_foot_slip_is_what_simulation_frames_say(sample_db):
    """simulation.foot_slip_mm recomputed with pandas from the soles stored in simulation_frames:
    over each planned stance without its first and last sample, the simulated sole midpoint's
    horizontal travel since the stance began, less the plan's own travel of it; the worst, mm."""
    derived, _ = sample_db
    con = catalog.connect(derived)
    sims = con.execute("SELECT walk_id, variant, trajectory, foot_slip_mm FROM simulation").df()
    frames = con.execute("SELECT * FROM simulation_frames ORDER BY walk_id, variant, trajectory, frame").df()
    con.close()
    got = {}
    for key, f in frames.groupby(["walk_id", "variant", "trajectory"]):
        worst = []
        for side in ("left", "right"):
            down = f[f"{side}_down"].to_numpy(bool)
            inner = down & np.r_[False, down[:-1]] & np.r_[down[1:], False]
            run = np.cumsum(inner & ~np.r_[False, inner[:-1]])
            g = pd.DataFrame({"run": run, "sx": f[f"{side}_sole_x_m"].to_numpy(), "sy": f[f"{side}_sole_y_m"].to_numpy(),
                              "px": f[f"{side}_planned_sole_x_m"].to_numpy(),
                              "py": f[f"{side}_planned_sole_y_m"].to_numpy()})[inner]
            moved = g.groupby("run")[["sx", "sy", "px", "py"]].transform(lambda c: c - c.iloc[0])
            d = np.hypot(moved.sx - moved.px, moved.sy - moved.py).dropna()
            worst += list(d)
        got[key] = 1e3 * max(worst) if worst else np.nan
    assert len(got) == len(sims) >= 5
    for r in sims.itertuples():
        want = got[(r.walk_id, r.variant, r.trajectory)]
        assert (pd.isna(r.foot_slip_mm) and np.isnan(want)) or r.foot_slip_mm == pytest.approx(want, rel=1e-9), r
    assert sims.foot_slip_mm.max() > 5.0          # a replay that slips is among them (the stair descent before)


def test_every_planned_walk_has_its_strip_of_the_expected_size(sample_db):
    """Where MuJoCo can render offscreen, every walk's strip is a PNG of STRIP_FRAMES pictures of
    STRIP_SIZE; a renderer that fails fails the walk's unit (stage_failures), never a note."""
    from matplotlib import image

    if simulate.GL_BACKEND is None:
        pytest.skip("no OpenGL for offscreen rendering here (no display, OSMesa or EGL; Debian: libosmesa6)")
    derived, _ = sample_db
    sims = catalog.connect(derived).execute("SELECT * FROM simulation WHERE trajectory = 'after'").df()
    assert len(sims) and sims.strip_png.notna().all() and sims.strip_note.isna().all(), sims.strip_note.tolist()
    width, height = simulate.STRIP_SIZE
    for png in sims.strip_png:
        pixels = image.imread(derived / png)
        assert pixels.shape[:2] == (height, width * simulate.STRIP_FRAMES)
        assert pixels[..., :3].std() > 0.05          # a picture, not a blank


def test_the_same_walk_simulates_to_the_same_numbers(sample_db, h7):
    derived, _ = sample_db
    b, mass, frames, t, trajs, down, target = _walk(derived)
    one, two = (physics.simulate(b, mass, t, trajs["after"], down, target) for _ in range(2))
    clock = ("wall_s", "realtime_x")
    assert {k: v for k, v in one.summary.items() if k not in clock} == \
        {k: v for k, v in two.summary.items() if k not in clock}
    np.testing.assert_array_equal(one.cop, two.cop)
    np.testing.assert_array_equal(one.base, two.base)


def test_a_stair_plans_treads_hold_its_feet_and_nothing_else(h7):
    """Up 3 treads of 0.10 m: one box per raised stance at its height, no planned sole below a
    box's top inside it."""
    from pipeline.core import footsteps
    fs = footsteps.stairs(h7, treads=3, rise_m=0.10, run_m=0.30, swing_s=0.8, double_s=0.2, dt_s=0.05)
    walk = footsteps.plan(h7, fs)
    floor, boxes = physics.terrain(h7, walk.Q, walk.down)
    assert floor == pytest.approx(0.0, abs=1e-6)
    tops = sorted({round(b[5], 3) for b in boxes})
    assert tops == pytest.approx([0.1, 0.2, 0.3], abs=1e-3)
    grid = mjcf.sole_grid(h7, walk.Q)
    pts = np.concatenate([grid[s].reshape(-1, 3) for s in sides.LETTERS])
    for cx, cy, yaw, hl, hw, top in boxes:
        R = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
        uv = (pts[:, :2] - [cx, cy]) @ R.T
        inside = (np.abs(uv[:, 0]) < hl - 1e-3) & (np.abs(uv[:, 1]) < hw - 1e-3)
        assert (pts[inside, 2] > top - 0.003).all()
