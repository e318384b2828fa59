"""pipeline/core/gait_scores.py on synthetic curves whose scores are computed by hand."""
import numpy as np
import pandas as pd
import pytest

from pipeline.core import gait_scores as gs

PCT = np.arange(101)


def _rows(subject, capture, side, cycle, joint, dof, deg):
    return pd.DataFrame({"subject_id": subject, "capture_id": capture, "side": side, "cycle": cycle, "joint": joint,
                         "dof": dof, "pct": PCT.astype(np.int32), "angle_rad": np.radians(deg)})


def _shape(k):
    """A made-up reference curve of variable k, deg."""
    return 10.0 * np.sin(2 * np.pi * PCT / 100 + k) + k


def _walk(offsets_left, offsets_right, cycles=2):
    """A capture whose cycles are the reference shape plus each variable's offset, alternately
    +o and -o over its cycles (so the GVS is |o| exactly)."""
    parts = []
    for side, offsets in (("left", offsets_left), ("right", offsets_right)):
        s = side[0]
        for k, (name, joint, dof) in enumerate(gs.VARIABLES):
            if name not in offsets:
                continue
            for c in range(1, cycles + 1):
                sign = 1.0 if c % 2 else -1.0
                parts.append(_rows("p", "walk", side, c, joint.format(s=s), dof, _shape(k) + sign * offsets[name]))
    return gs.baker_variables(pd.concat(parts, ignore_index=True))


def _reference():
    return pd.DataFrame([{"variable": name, "pct": p, "mean_deg": _shape(k)[p]}
                         for k, (name, _, _) in enumerate(gs.VARIABLES) for p in gs.POINTS])


def test_gvs_and_gps_are_the_hand_computation():
    """Offsets 1..9 deg on the left, 2x that on the right's six sided variables: each GVS is its
    offset; the left GPS sqrt(285/9), the right sqrt(4 * 271/6) (no pelvis), the overall the
    RMS of all fifteen."""
    names = [n for n, _, _ in gs.VARIABLES]
    left = {n: float(k + 1) for k, n in enumerate(names)}
    right = {n: 2.0 * (k + 1) for k, n in enumerate(names)}           # the pelvis' are not scored on the right
    out = gs.scores(_walk(left, right), _reference()).set_index(["side", "variable"])
    for n in names:
        assert out.loc[("left", n), "score_deg"] == pytest.approx(left[n], abs=1e-9)
        if n not in gs.PELVIS:
            assert out.loc[("right", n), "score_deg"] == pytest.approx(right[n], abs=1e-9)
    assert ("right", "pelvic tilt") not in out.index
    sided = [right[n] for n in names if n not in gs.PELVIS]           # 8, 10, ..., 18
    assert out.loc[("left", "GPS"), "score_deg"] == pytest.approx(np.sqrt(285 / 9), abs=1e-9)
    assert out.loc[("right", "GPS"), "score_deg"] == pytest.approx(np.sqrt(4 * (16 + 25 + 36 + 49 + 64 + 81) / 6),
                                                                   abs=1e-9)
    assert out.loc[("overall", "GPS"), "score_deg"] == pytest.approx(
        np.sqrt((285 + sum(v * v for v in sided)) / 15), abs=1e-9)
    assert out.loc[("left", "GPS"), "variables"] == 9 and out.loc[("right", "GPS"), "variables"] == 6
    assert out.loc[("overall", "GPS"), "variables"] == 15 and out.loc[("overall", "GPS"), "cycles"] == 4


def test_a_curve_off_the_reference_by_a_sine_scores_its_rms_over_the_51_points():
    """A knee off by 5 sin(2 pi pct/100): at the 51 points pct = 2k the squares sum to
    25 sin^2(2 pi k/50) over k = 0..50, that is 25 x 25 (50 evenly spaced points of sin^2
    sum to 25; k = 50 adds 0), so the GVS is sqrt(25 x 25/51) = 5 sqrt(25/51)."""
    k = [n for n, _, _ in gs.VARIABLES].index("knee flexion")
    rows = _rows("p", "walk", "left", 1, "knee_l", "flexion", _shape(k) + 5.0 * np.sin(2 * np.pi * PCT / 100))
    out = gs.scores(gs.baker_variables(rows), _reference()).set_index(["side", "variable"])
    assert out.loc[("left", "knee flexion"), "score_deg"] == pytest.approx(5.0 * np.sqrt(25 / 51), abs=1e-9)
    # one variable: the GPS is that GVS; a variable the walk lacks is not in it
    assert out.loc[("left", "GPS"), "score_deg"] == pytest.approx(5.0 * np.sqrt(25 / 51), abs=1e-9)
    assert out.loc[("left", "GPS"), "variables"] == 1


def test_the_reference_weights_each_subject_once_and_takes_the_pelvis_from_left_cycles():
    """Subject a has four cycles at 10 deg, b one at 0, c one at 2: the reference mean is 4
    (not 7, the mean over cycles) and its SD the SD of (10, 0, 2). Right cycles' pelvis (at
    100 deg here) stay out."""
    parts = [_rows("a", "a1", "left", c, "knee_l", "flexion", np.full(101, 10.0)) for c in range(1, 5)]
    parts += [_rows("b", "b1", "right", 1, "knee_r", "flexion", np.zeros(101)),
              _rows("c", "c1", "left", 1, "knee_l", "flexion", np.full(101, 2.0))]
    parts += [_rows(s, f"{s}1", "left", 1, "pelvis", "tilt", np.full(101, v)) for s, v in (("a", 1.0), ("b", 2.0),
                                                                                        ("c", 6.0))]
    parts += [_rows(s, f"{s}1", "right", 1, "pelvis", "tilt", np.full(101, 100.0)) for s in "abc"]
    ref = gs.reference(gs.baker_variables(pd.concat(parts, ignore_index=True))).set_index(["variable", "pct"])
    assert len(ref.loc["knee flexion"]) == 51
    assert ref.loc[("knee flexion", 50), "mean_deg"] == pytest.approx(4.0, abs=1e-12)
    assert ref.loc[("knee flexion", 50), "sd_deg"] == pytest.approx(np.std([10.0, 0.0, 2.0], ddof=1), abs=1e-12)
    assert ref.loc[("knee flexion", 0), "subjects"] == 3
    assert ref.loc[("pelvic tilt", 20), "mean_deg"] == pytest.approx(3.0, abs=1e-12)


def test_a_sided_curve_on_the_other_sides_cycle_is_not_scored():
    """A left hip on a right cycle (the other leg's stride) is not that side's variable."""
    rows = _rows("p", "w", "right", 1, "hip_l", "flexion", np.zeros(101))
    assert gs.baker_variables(rows).empty
