"""Why a simulated walk fell (pipeline/sim/falls.py): each cause on hand-made arrays with a known
answer, and on bodies that must fall in MuJoCo for a known reason."""
import numpy as np
import pytest

from pipeline.sim import falls, physics


def test_a_sole_that_drifts_during_its_stance_slipped_when_it_passed_the_limit():
    n = 100
    stance = np.r_[np.zeros(10, bool), np.ones(80, bool), np.zeros(10, bool)]
    plan = np.zeros((n, 2)) + [0.3, 0.1]
    sim = plan.copy()
    sim[10:90, 0] += np.linspace(0, 0.04, 80)          # 40 mm over the stance, 0.5 mm a sample
    flag = falls.slipped(sim, plan, stance)
    first = np.flatnonzero(flag)[0]
    assert 1e3 * (sim[first, 0] - sim[10, 0]) > falls.SLIP_MM >= 1e3 * (sim[first - 1, 0] - sim[10, 0])
    assert not flag[:10].any() and not flag[90:].any()
    # the plan's own motion of the sole is no slip (a heel pivoting on its toe moves as planned)
    assert not falls.slipped(sim, sim + 0.01, stance).any()


def test_a_sole_rolling_about_an_edge_is_named_by_the_edge():
    stance = np.ones(4, bool)
    mm = 1e-3
    flag, edge = falls.tipping(np.array([0, 20, 0, 20]) * mm, np.array([0, 0, 20, 20]) * mm, stance)
    assert flag.tolist() == [False, True, True, True]
    assert edge[1:].tolist() == ["toe edge", "heel edge", "off the floor"]
    assert not falls.tipping(np.full(4, 0.05), np.zeros(4), np.zeros(4, bool))[0].any()   # a swing foot rises
    # a rise is over the plan: a heel the plan lifts (heel-off) and the body lifts is no tipping
    assert falls.rise(np.array([0.03]), np.array([0.03]), 0.0)[0] == 0.0
    # a toe the plan puts 16 mm under the floor, held up by the floor, is no tipping either
    assert falls.rise(np.array([0.0]), np.array([-0.016]), 0.0)[0] == 0.0
    assert falls.rise(np.array([0.02]), np.array([0.0]), 0.0)[0] == pytest.approx(0.02)


def test_a_sole_that_sinks_below_its_plan_went_through_the_floor_or_dropped_onto_it():
    stance = np.ones(3, bool)
    plan = np.array([[0.0, 0.0], [0.03, 0.03], [0.0, 0.0]])         # the middle sample's sole 30 mm up
    sim = np.array([[0.0, 0.0], [0.0, 0.0], [-0.02, -0.02]])        # the body on the floor; then 20 mm through it
    flag, cause = falls.sinking(sim, plan, 0.0, stance)
    assert flag.tolist() == [False, True, True]
    assert cause[1:].tolist() == ["stance_above_floor", "foot_through_floor"]


def test_the_plans_zmp_outside_the_soles_down():
    heel = {"l": np.array([[0.0, 0.1, 0]] * 3), "r": np.array([[0.0, -0.1, 0]] * 3)}
    toe = {"l": np.array([[0.2, 0.1, 0]] * 3), "r": np.array([[0.2, -0.1, 0]] * 3)}
    both = {"l": np.ones(3, bool), "r": np.ones(3, bool)}
    zmp = np.array([[0.1, 0.0], [0.25, 0.0], [0.1, 0.0]])
    gap = falls.outside(zmp, heel, toe, 0.05, both)
    assert gap[0] == 0.0 and gap[1] == pytest.approx(0.05)      # 50 mm beyond the toes
    corner = falls.outside(np.array([[0.208, 0.158]]), {"l": heel["l"][:1]}, {"l": toe["l"][:1]}, 0.05,
                           {"l": np.ones(1, bool)})
    assert corner[0] == pytest.approx(np.hypot(0.008, 0.008))    # beyond a corner: to the corner, not the edge
    end_on = falls.outside(np.array([[0.0, 0.0]]), {"l": heel["l"][:1]}, {"l": heel["l"][:1]}, 0.0,
                           {"l": np.ones(1, bool)})
    assert end_on[0] == pytest.approx(0.1)                      # a sole seen end on: a point
    left_only = {"l": np.ones(3, bool), "r": np.zeros(3, bool)}
    assert falls.outside(zmp, heel, toe, 0.05, left_only)[0] == pytest.approx(0.05)   # 50 mm right of the left sole
    assert np.isnan(falls.outside(zmp, heel, toe, 0.05, {"l": np.zeros(3, bool), "r": np.zeros(3, bool)})).all()


def test_the_cause_is_the_one_present_before_the_fall_that_began_first():
    ts = np.arange(0, 2.0, 0.01)
    early = (ts > 0.2) & (ts < 0.5)                   # over before the window: not a cause
    slip = ts > 1.2
    torque = ts > 1.4
    triggers = [("tracking_error", "knee", ts, early), ("torque_limit", "hip", ts, torque),
                ("foot_slip", "left", ts, slip)]
    cause, at, where = falls.first_cause(1.8, triggers)
    assert (cause, where) == ("foot_slip", "left") and at == pytest.approx(1.21)
    # a joint at its limit since 1.1 s (held long enough from 1.3 s) began before the slip
    triggers.append(("torque_limit", "knee", ts, falls.held(ts > 1.1, 20), ts > 1.1))
    assert falls.first_cause(1.8, triggers)[:3:2] == ("torque_limit", "knee")
    assert falls.first_cause(1.8, triggers)[1] == pytest.approx(1.11)
    # one tipping episode that changes edge is one trigger, named as it was when it hit the window
    edge = np.where(ts < 1.5, "left toe edge", "left heel edge")
    assert falls.first_cause(1.8, [("sole_tipping", edge, ts, ts > 1.0)]) == ("sole_tipping", pytest.approx(1.01),
                                                                              "left toe edge")
    assert falls.first_cause(1.1, triggers[:3])[0] == "unknown"          # the window 0.6-1.1 s holds none
    assert falls.first_cause(0.9, triggers)[:3:2] == ("tracking_error", "knee")
    assert falls.first_cause(None, triggers) == (None, None, None)
    assert falls.held(np.array([1, 1, 0, 1, 1, 1], bool), 3).tolist() == [False] * 5 + [True]


def test_a_lean_past_the_toes_tips_the_soles_over_their_toes(h7):
    """Standing with the base 0.25 m ahead of the ankles and the plan's ZMP between the feet:
    the heels rise first (measured at 0.34 s, the fall at 0.85 s); with the plan's ZMP at the
    lean point, the plan itself asks for a ZMP outside the soles from the start."""
    from test_simulate import _standing
    t, Q, down = _standing(h7, lean_m=0.25)
    s = physics.simulate(h7, 55.6, t, Q, down, np.zeros((len(t), 2))).summary
    assert s["fell"] and s["fall_cause"] == "sole_tipping" and s["fall_cause_where"].endswith("toe edge")
    assert 0 < s["fall_cause_s"] < s["time_to_fall_s"]
    s = physics.simulate(h7, 55.6, t, Q, down, np.tile([0.25, 0.0], (len(t), 1))).summary
    assert s["fall_cause"] == "zmp_outside_sole" and s["fall_cause_s"] == 0.0
    still = physics.simulate(h7, 55.6, *_standing(h7)[:3], np.zeros((len(t), 2))).summary
    assert not still["fell"] and still["fall_cause"] is None
