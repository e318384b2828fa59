"""Planted feet (pipeline/core/planting.py): a phantom's planned walk with its stance feet spoiled the
way measured feet are (sliding, floating, tilted, landing toes up, rolling off the toes) must
come back planted, with known answers; and the shipped capture's planted walk is exact."""
import numpy as np
import pytest

from pipeline.body import human, sides
from pipeline.core import biped as bp
from pipeline.core import footsteps, phantom, planting
from pipeline.sim import mjcf

SLIDE_M, FLOAT_M, TILT_RAD = 0.02, 0.008, np.radians(5.0)
STRIKE_RAD, OFF_RAD = np.radians(15.0), np.radians(35.0)


@pytest.fixture(scope="module")
def walk():
    b = bp.of_human(human.build_model(phantom.phantom_body(1.75, 70.0, "M")))
    return b, footsteps.plan(b, footsteps.forward(b, steps=4, step_m=0.3, dt_s=0.01))


def _spoiled(b, w):
    """Footstep frames (side -> (n, 4, 4)) of the planned feet as a capture shows them: each
    stance drifting SLIDE_M forward and FLOAT_M up, tilted TILT_RAD across, landing STRIKE_RAD
    toes up (about the heel) and leaving OFF_RAD toes down (about the toe), linearly over
    its first and last quarter; each swing carrying that from one stance to the next."""
    out = {}
    for s in sides.LETTERS:
        rows = w.feet[s].copy()
        roll = np.zeros(len(rows))
        H, P = np.array([b.sole[s][0, 0], 0, 0]), np.array([b.sole[s][1, 0], 0, 0])
        for a, e in bp.stances(w.down[s]):
            k = e - a
            u = np.linspace(0.0, 1.0, k)
            flat = rows[a:e].copy()
            flat[:, 0] += SLIDE_M * u * np.cos(flat[:, 3])
            flat[:, 1] += SLIDE_M * u * np.sin(flat[:, 3])
            flat[:, 2] += FLOAT_M * u
            strike = np.clip(1 - u / 0.25, 0, 1) * -STRIKE_RAD
            off = np.clip((u - 0.75) / 0.25, 0, 1) * OFF_RAD
            rows[a:e] = np.where((u < 0.5)[:, None], planting.pivot_rows(flat, H, strike),
                                 planting.pivot_rows(flat, P, off))
            roll[a:e] = TILT_RAD
        # and continuous: the spoiling eased out and in over each swing, as a capture's would be
        n = len(rows)
        delta = rows - w.feet[s]
        for a, e in planting.swings(bp.stances(w.down[s]), n):
            d0 = delta[a - 1] if a > 0 else delta[e]
            d1 = delta[e] if e < n else d0
            u = ((np.arange(a, e) - a + 1) / (e - a + 1))[:, None]
            rows[a:e] = w.feet[s][a:e] + d0 + (d1 - d0) * (3 * u ** 2 - 2 * u ** 3)
            roll[a:e] = TILT_RAD
        F = bp.step_frames(rows)
        c, sn = np.cos(roll), np.sin(roll)
        Rx = np.zeros((len(rows), 3, 3))
        Rx[:, 0, 0], Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = 1, c, -sn, sn, c
        F[:, :3, :3] = F[:, :3, :3] @ Rx
        out[s] = F
    return out


def test_spoiled_stance_feet_come_back_planted_on_one_floor(walk):
    b, w = walk
    feet = planting.human_feet(b, _spoiled(b, w), w.down)
    # a level walk: one floor, the lowest the spoiled soles reach (floating by FLOAT_M does not lift it)
    assert len({fp[3] for fp in feet.footprints}) == 1
    assert feet.footprints[0][3] == pytest.approx(0.0, abs=1e-9)
    for s in sides.LETTERS:
        for a, e in bp.stances(w.down[s]):
            fp = feet.planted[s][a]
            assert np.allclose(feet.planted[s][a:e], fp)       # one footprint for the whole stance
            flat = ~(feet.heel_off[s][a:e] | feet.heel_on[s][a:e])
            assert flat.sum() > 0.2 * (e - a)
            assert np.allclose(feet.rows[s][a:e][flat, :4], fp) and np.allclose(feet.rows[s][a:e][flat, 4], 0.0)
            # the footprint is where the spoiled foot lay at its flattest: within the drift
            assert np.hypot(*(fp[:2] - w.feet[s][a, :2])) < SLIDE_M + 1e-9


def test_a_rolling_foot_keeps_its_edge_and_its_centre_of_pressure_on_it(walk):
    b, w = walk
    feet = planting.human_feet(b, _spoiled(b, w), w.down)
    for s in sides.LETTERS:
        F = bp.step_frames(feet.rows[s])
        plant = bp.step_frames(np.column_stack([feet.planted[s], np.zeros(len(F))]))
        for edge, mask, u in ((b.sole[s][1, 0], feet.heel_off[s], 1.0), (b.sole[s][0, 0], feet.heel_on[s], 0.0)):
            assert mask.any()
            p = np.array([edge, 0.0, 0.0, 1.0])
            assert np.allclose((F[mask] @ p)[:, :3], (plant[mask] @ p)[:, :3], atol=1e-12)
            assert np.allclose(feet.roll[s][mask], u)
        # a level walk: the roll is the spoiled one less TOE_OFF_RAD (eased): at toe off 35 - 10 - 0.75 deg
        for a, e in bp.stances(w.down[s]):
            if 0 < a and e < len(F):
                assert np.degrees(feet.rows[s][e - 1, 4]) == pytest.approx(
                    np.degrees(OFF_RAD - planting.TOE_OFF_RAD - planting.EASE_RAD / 2), abs=1e-6)


def test_a_foot_on_a_level_floor_stays_flat_longer_than_on_a_stair(walk):
    """The same spoiled feet on a level walk and on stairs (footsteps.stairs, 16 cm risers):
    from heel-off the level walk's foot stays flat until the spoiled pitch has risen TOE_OFF_RAD
    (10 deg), the stair's only HEEL_OFF_RAD (2 deg), where the trailing heel's rise is the leg's
    reach; at toe off both have rolled the rest (35 deg less the threshold and half the ease)."""
    b, w = walk
    stairs = footsteps.plan(b, footsteps.stairs(b, treads=3, dt_s=0.01))
    for plan, off, level in ((w, planting.TOE_OFF_RAD, True), (stairs, planting.HEEL_OFF_RAD, False)):
        feet = planting.human_feet(b, _spoiled(b, plan), plan.down)
        assert (len({fp[3] for fp in feet.footprints}) == 1) == level
        for s in sides.LETTERS:
            for a, e in bp.stances(plan.down[s]):
                if 0 < a and e < len(plan.down[s]):
                    k = e - a
                    u = np.linspace(0.0, 1.0, k)
                    rise = np.clip((u - 0.75) / 0.25, 0, 1) * OFF_RAD
                    pitch = feet.rows[s][a:e, 4]
                    assert np.all(pitch[(u > 0.5) & (rise <= off)] == 0.0)          # flat up to the threshold
                    # (within 0.1 deg: the stair plan's own feet pitch a little in stance)
                    assert np.degrees(pitch[-1]) == pytest.approx(
                        np.degrees(OFF_RAD - off - planting.EASE_RAD / 2), abs=0.1)


def test_swings_leave_and_land_as_planted_without_a_jump(walk):
    b, w = walk
    feet = planting.human_feet(b, _spoiled(b, w), w.down)
    for s in sides.LETTERS:
        rows = feet.rows[s]
        step = np.abs(np.diff(rows[:, :3], axis=0)).max()
        assert step < 0.05                                   # no sample jumps (a swing moves < 5 cm a sample)
        for a, e in planting.swings(bp.stances(w.down[s]), len(rows)):
            if 0 < a and e < len(rows) - 1:
                v_off = rows[a] - rows[a - 1]                # leaves moving as the planted foot did...
                v_planted = rows[a - 1] - rows[a - 2]
                assert np.abs(v_off - v_planted)[:3].max() < 0.2 * np.abs(rows[a + 5] - rows[a + 4])[:3].max() + 1e-3
                assert np.abs(rows[e] - rows[e - 1])[:3].max() < 2e-3   # ...and lands all but still


def test_floor_levels_make_a_level_walk_one_floor_and_keep_a_stairs_treads():
    assert planting.floor_levels([0.010, 0.004, 0.030, 0.012], 0.03, 0.08) == [0.011] * 4
    stairs = [0.0, -0.18, -0.36, -0.355, -0.54]
    assert planting.floor_levels(stairs, 0.03, 0.08) == [0.0, -0.18, -0.36, -0.36, -0.54]
    assert planting.floor_levels([0.0, 0.012, 0.025], 0.01) == [0.0, 0.012, 0.025]     # a robot's 1 cm rule


def test_the_captured_walk_is_planted_exactly_and_its_soles_are_the_replays(sample_db):
    """The shipped capture: the legs re-solved to every planted foot, and the physics replay's
    sole boxes (pipeline/sim/mjcf.py) flat on each stance's floor wherever the foot is flat."""
    from pipeline import store
    from pipeline.core import retime
    derived, _ = sample_db
    model = human.load_urdf(derived / "models" / "pycgm.subject01.urdf")
    t = {n: store.read(derived, n, "pycgm", "pycgm.subject01.Movement_trial")
         for n in ("joint_angles", "pelvis_pose", "gait_events")}
    _, tt, Q, down = retime.captured_walk(model, 120.0, t["joint_angles"], t["pelvis_pose"], t["gait_events"], 6.0)
    b = bp.of_human(model)
    p = planting.planted_walk(b, Q, down, float(np.median(np.diff(tt))))
    assert p.ik_error_m < 1e-6 and 0.0 < p.base_drop_m < 0.1        # measured 58 mm on the stair descent
    grid = mjcf.sole_grid(b, p.Q)
    for s in sides.LETTERS:
        flat = down[s] & ~p.feet.heel_off[s] & ~p.feet.heel_on[s]
        assert flat.sum() > 30
        z = grid[s][flat, :, 2]
        assert np.abs(z - p.feet.ground[s][flat, None]).max() < 1e-6
    # the stair descent keeps its treads: five floors 0.16-0.21 m apart
    levels = sorted({round(fp[3], 4) for fp in p.feet.footprints})
    assert len(levels) == 5 and 0.15 < np.diff(levels).min() and np.diff(levels).max() < 0.22


def test_a_foot_lifted_before_its_toe_off_event_is_off_from_its_lift(walk):
    """Each stance's last 8 frames lifted 12 mm a frame (a late toe-off event): the stance ends
    OVERLAP frames into the other foot's stance after the last frame within LIFT_M (here the
    first lifted one, 12 mm), or where the other foot lands if that is later; strikes stay."""
    b, w = walk
    n = len(w.down["l"])
    F = {}
    for s in sides.LETTERS:
        rows = w.feet[s].copy()
        for a, e in bp.stances(w.down[s]):
            if e < n:
                rows[e - 8:e, 2] += 0.012 * np.arange(1, 9)
        F[s] = bp.step_frames(rows)
    feet = planting.human_feet(b, F, w.down)
    ended = 0
    for s, o in (("l", "r"), ("r", "l")):
        for (a, e), (a2, e2) in zip(bp.stances(w.down[s]), bp.stances(feet.down[s])):
            assert a2 == a
            if e < n:
                lands = next(i for i in range(e - 8, e) if w.down[o][i])
                assert e2 == max(e - 7, lands) + planting.OVERLAP
                ended += e2 < e
    assert ended >= 4


def test_a_swing_the_walk_ends_in_keeps_the_planted_offset(walk):
    """The walk cut one frame after a toe off: the foot's last frame moves as the measured foot
    does (before, it went back to the measured path in one frame: the spoiling's centimetres)."""
    b, w = walk
    e = bp.stances(w.down["l"])[1][1]
    down = {s: d[:e + 1] for s, d in w.down.items()}
    F = {s: f[:e + 1] for s, f in _spoiled(b, w).items()}
    feet = planting.human_feet(b, F, down)
    rows = feet.rows["l"]
    measured = F["l"][:, :3, 3]
    assert not feet.down["l"][-1] and feet.down["l"][-2]
    assert np.abs(rows[-1, :3] - rows[-2, :3]).max() < np.abs(measured[-1] - measured[-2]).max() + 1e-3


def test_a_stance_lifted_from_its_first_double_support_is_shortened_at_its_end_only():
    """A left stance (frames 10-50) whose sole is over LIFT_M from frame 14 on, in the right
    foot's first double support (10-18) and its last (40-50): only the last double support is
    shortened (to its first OVERLAP frames), so the stance stays one (before, frames 16-17 were
    taken out too: two stances); the right foot is kept."""
    n = 60
    down = {"l": np.zeros(n, bool), "r": np.zeros(n, bool)}
    down["l"][10:50] = True
    down["r"][:18] = True
    down["r"][40:] = True
    low = {"l": np.where(np.arange(n) < 14, 0.0, 0.03), "r": np.zeros(n)}
    out = planting.lifted(low, down, {"l": [0.0], "r": [0.0, 0.0]})
    assert bp.stances(out["l"]) == [(10, 40 + planting.OVERLAP)]
    assert np.array_equal(out["r"], down["r"])


def test_a_robot_swing_comes_down_onto_its_footprint_from_above():
    """A swing skimming 2 mm over the floor for 0.4 m between two footprints: lifted so that its
    lowest point is at least APPROACH_SLOPE x its distance from the nearer footprint (within
    the envelope's 10 % margin everywhere but the eased ends), untouched where it is already
    that high, zero lift at both ends, and smooth (no sample's lift changes by more than 5 mm)."""
    n = 41
    u = planting.swing_phase(1, n + 1, n + 2)
    x = 0.4 * u
    rows = np.column_stack([x, np.zeros(n), np.full(n, 0.002), np.zeros(n), np.zeros(n)])
    far = np.minimum(x, 0.4 - x)
    out = planting.approach(rows, rows[:, 2], np.zeros(n), far, u)
    lift = out[:, 2] - rows[:, 2]
    inner = (u > 0.15) & (u < 0.85)
    assert np.all(out[inner, 2] >= planting.APPROACH_SLOPE * far[inner] - 1e-9)
    assert lift.max() == pytest.approx(1.1 * (planting.APPROACH_SLOPE * 0.2 - 0.002), rel=0.05)
    assert lift[0] < 1e-3 and lift[-1] < 1e-3
    assert np.abs(np.diff(lift)).max() < 0.005
    high = rows.copy()
    high[:, 2] = 0.1
    assert np.array_equal(planting.approach(high, high[:, 2], np.zeros(n), far, u), high)


def test_a_robot_swing_skimming_toward_its_footprint_is_planned_from_above():
    """H7's planted feet (robot_feet) for a human swing that skims 2 mm over the floor for the
    whole 0.4 m between two footprints of a flat foot, the other foot standing: in the middle
    70 % of the swing the robot's sole is at least APPROACH_SLOPE x its horizontal distance from
    the nearer footprint over the floor (the mid-swing clearance alone gave 10 mm, the cone asks
    30 mm there), and it leaves and lands on its footprints."""
    from pipeline.body import robots
    from pipeline.core import retargeting
    rb = bp.of_robot(*robots.load("h7"))
    n, a, e = 100, 30, 70
    x = np.clip((np.arange(n) - (a - 1)) / (e - a + 1), 0.0, 1.0) * 0.4
    z = np.where((np.arange(n) >= a) & (np.arange(n) < e), 0.002, 0.0)
    centre = {"l": np.column_stack([x, np.full(n, 0.1), z]), "r": np.tile([0.2, -0.1, 0.0], (n, 1))}
    down = {"l": (np.arange(n) < a) | (np.arange(n) >= e), "r": np.ones(n, bool)}
    flat = {s: np.zeros(n) for s in sides.LETTERS}
    feet = planting.robot_feet(rb, retargeting.load_mapping(), centre, {s: centre[s][:, 2] for s in sides.LETTERS},
                               flat, flat, down, {s: np.full(n, 0.5) for s in sides.LETTERS})
    rows, fp = feet.rows["l"], feet.planted["l"]
    u = planting.swing_phase(a, e, n)
    far = np.minimum(np.linalg.norm(rows[a:e, :2] - fp[a - 1, :2], axis=1), np.linalg.norm(rows[a:e, :2] - fp[e, :2], axis=1))
    mid = (u > 0.15) & (u < 0.85)
    assert np.all(np.abs(rows[a:e, 4]) < 1e-9)         # flat: its frame's height is its sole's
    assert np.all(rows[a:e, 2][mid] - feet.ground["l"][a:e][mid] >= planting.APPROACH_SLOPE * far[mid] - 1e-9)
    assert rows[a:e, 2].max() > 0.025
    assert np.allclose(rows[a - 1, :3], fp[a - 1, :3]) and np.allclose(rows[e, :3], fp[e, :3])


def test_robot_footprints_on_different_treads_are_moved_apart_across_their_soles():
    """Two H7 footprints overlapping by 40 mm across (and half their length along): one on the
    floor, the other's stance after it on a 0.15 m tread. The later one moves across its own
    sole only (its position along its sole and its yaw kept), away from the other (either way),
    until the soles are STAIR_GAP_M apart; the footprints given are not changed. On one floor,
    or 5 mm apart in line on different treads, footprints stay where they are."""
    from pipeline.body import robots
    rb = bp.of_robot(*robots.load("h7"))
    hw = abs(rb.sole["l"][0, 1])
    length = rb.sole["l"][1, 0] - rb.sole["l"][0, 0]
    yaw = np.radians(10.0)
    first = np.array([0.0, 0.0, 0.0, 0.0, 0.0])
    for side in (1.0, -1.0):
        later = np.array([0.13, side * (2 * hw - 0.04), 0.15, yaw, 0.0])
        assert (planting.sole_overlap(rb.sole["r"], first, rb.sole["l"], later) > 0.0).all()
        given = {"r": [first.copy()], "l": [later.copy()]}
        out = planting.apart(rb.sole, given, {"r": [0], "l": [10]}, {"r": [0.0], "l": [0.15]})
        assert np.array_equal(given["l"][0], later) and np.array_equal(out["r"][0], first)
        d = out["l"][0][:2] - later[:2]
        assert d @ [np.cos(yaw), np.sin(yaw)] == pytest.approx(0.0, abs=1e-12)
        assert side * (d @ [-np.sin(yaw), np.cos(yaw)]) > 0.04          # away from the other foot
        # apart across the later sole by the gap (a separating axis: the soles do not overlap)
        assert planting.sole_overlap(rb.sole["l"], out["l"][0], rb.sole["r"], first)[1] == pytest.approx(-planting.STAIR_GAP_M)
        level = planting.apart(rb.sole, given, {"r": [0], "l": [10]}, {"r": [0.0], "l": [0.0]})
        assert np.array_equal(level["l"][0], later)
    ahead = np.array([length + 0.005, 0.0, 0.15, 0.0, 0.0])        # 5 mm beyond the first's toe, in line
    out = planting.apart(rb.sole, {"r": [first], "l": [ahead]}, {"r": [0], "l": [10]}, {"r": [0.0], "l": [0.15]})
    assert np.array_equal(out["l"][0], ahead)


def test_a_robot_heel_leaving_a_tread_clears_it_until_it_is_past_its_edge():
    """A flat H7 foot stepping down 0.15 m from a tread to the floor 0.35 m ahead, its path
    going down in a straight line from the start (its heel would sweep through the tread it
    stands on). In the middle 70 % of the swing, no point of its sole over that tread is less
    than SWING_CLEARANCE_M above it; past the tread it only comes down; it leaves and lands on
    its footprints."""
    from pipeline.body import robots
    from pipeline.core import retargeting
    rb = bp.of_robot(*robots.load("h7"))
    n, a, e = 100, 30, 70
    u = np.clip((np.arange(n) - (a - 1)) / (e - a + 1), 0.0, 1.0)
    centre = {"l": np.column_stack([0.35 * u, np.full(n, 0.1), 0.15 * (1 - u)]), "r": np.tile([0.2, -0.1, 0.0], (n, 1))}
    down = {"l": (np.arange(n) < a) | (np.arange(n) >= e), "r": np.ones(n, bool)}
    flat = {s: np.zeros(n) for s in sides.LETTERS}
    feet = planting.robot_feet(rb, retargeting.load_mapping(), centre, {s: centre[s][:, 2] for s in sides.LETTERS},
                               flat, flat, down, {s: np.full(n, 0.5) for s in sides.LETTERS})
    rows, fp = feet.rows["l"], feet.planted["l"]
    assert fp[a - 1, 2] == pytest.approx(0.15) and fp[e, 2] == pytest.approx(0.0)
    hx, tx = rb.sole["l"][0, 0], rb.sole["l"][1, 0]
    heel, tip = rows[:, 0] + hx, rows[:, 0] + tx             # flat and straight ahead (yaw 0)
    tread = (fp[a - 1, 0] + hx, fp[a - 1, 0] + tx)
    w = planting.swing_phase(a, e, n)
    mid = (w > 0.15) & (w < 0.85)
    over = mid & (heel[a:e] < tread[1])                      # some of the sole still over the tread
    assert over.sum() > 5 and np.all(rows[a:e, 2][over] >= 0.15 + planting.SWING_CLEARANCE_M - 1e-9)
    assert np.all(rows[a:e, 4] == 0.0) and tip[e - 1] > tread[1]
    assert np.allclose(rows[a - 1, :3], fp[a - 1, :3]) and np.allclose(rows[e, :3], fp[e, :3])
    past = np.flatnonzero(heel[a:e] >= tread[1]) + a
    assert past.size > 3 and np.all(np.diff(rows[past[0]:e + 1, 2]) <= 1e-12)
