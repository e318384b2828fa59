"""Summary indices of a walk's kinematics against a reference group: the Gait Variable Scores
(GVS), the Gait Profile Score (GPS) and the Movement Analysis Profile (MAP) of Baker et al.
(2009), and the reference's own curves.

Every function here is pure: curves in, numbers out, degrees throughout.

References
----------
.. [1] Baker R, McGinley JL, Schwartz MH, Beynon S, Rozumalski A, Graham HK, Tirosh O (2009).
   The Gait Profile Score and Movement Analysis Profile. Gait & Posture 30(3):265-269.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

# Baker et al.'s nine variables: (name, joint, dof) in joint_angles' names, "{s}" the side letter
VARIABLES = (
    ("pelvic tilt", "pelvis", "tilt"), ("pelvic obliquity", "pelvis", "obliquity"),
    ("pelvic rotation", "pelvis", "rotation"), ("hip flexion", "hip_{s}", "flexion"),
    ("hip adduction", "hip_{s}", "adduction"), ("hip rotation", "hip_{s}", "internal_rotation"),
    ("knee flexion", "knee_{s}", "flexion"), ("ankle dorsiflexion", "ankle_{s}", "dorsiflexion"),
    ("foot progression", "foot_{s}", "progression"),
)
PELVIS = frozenset(name for name, joint, _ in VARIABLES if joint == "pelvis")
POINTS = np.arange(0, 101, 2)        # every 2 % of the cycle: Baker's 51 points
MIN_SUBJECTS = 3


NAME = {(joint.format(s=s), dof): name for name, joint, dof in VARIABLES for s in "lr"}   # (joint, dof) -> name


def baker_variables(curves: pd.DataFrame) -> pd.DataFrame:
    """``cycle_curves`` rows reduced to Baker's variables at his 51 points, in degrees.

    Parameters
    ----------
    curves : pandas.DataFrame
        ``cycle_curves`` rows: ``side``, ``joint``, ``dof``, ``pct`` (%), ``angle_rad`` (rad), and
        whatever else identifies a cycle (``capture_id``, ``cycle``, a subject).

    Returns
    -------
    pandas.DataFrame
        The rows of the nine variables at 0, 2, ..., 100 %, with ``variable`` (its name) and
        ``deg``; a sided variable only on its own side's cycles (a left hip on left cycles).
    """
    c = curves[curves["pct"].isin(POINTS)]
    name = [NAME.get(k) for k in zip(c["joint"], c["dof"])]
    c = c.assign(variable=name, deg=np.degrees(c["angle_rad"].to_numpy(float)))
    own = (c["joint"] == "pelvis") | (c["joint"].str[-1] == c["side"].str[0])
    return c[c["variable"].notna() & own]


def reference(curves: pd.DataFrame, subject: str = "subject_id") -> pd.DataFrame:
    """A reference group's mean and SD curves, each subject weighted once.

    Each subject's curve is the mean over his cycles (both sides; the pelvis on left cycles
    only, as Baker et al. score it); the group's mean and sample SD are over the subjects.

    Parameters
    ----------
    curves : pandas.DataFrame
        ``baker_variables`` rows of the group, with a ``subject`` column.
    subject : str, default "subject_id"
        The column naming each row's subject.

    Returns
    -------
    pandas.DataFrame
        ``variable``, ``pct`` (%), ``mean_deg``, ``sd_deg`` (deg; NaN with one subject),
        ``subjects`` (how many had the variable).
    """
    c = curves[(curves["joint"] != "pelvis") | (curves["side"] == "left")]
    per_subject = c.groupby([subject, "variable", "pct"], sort=False)["deg"].mean().reset_index()
    g = per_subject.groupby(["variable", "pct"])["deg"]
    return pd.DataFrame({"mean_deg": g.mean(), "sd_deg": g.std(ddof=1), "subjects": g.count()}).reset_index()


def gait_variable_score(cycles: np.ndarray, ref: np.ndarray) -> float:
    """GVS: the RMS difference of a variable's cycles from the reference's mean, deg.

    Parameters
    ----------
    cycles : (k, 51) ndarray
        The variable over each of k cycles at 0, 2, ..., 100 %, deg.
    ref : (51,) ndarray
        The reference's mean at the same points, deg.

    Returns
    -------
    float
        sqrt(mean over cycles and points of (x - ref)^2), deg (Baker et al. 2009: the RMS over
        the cycle; over several cycles, the RMS over all of them).
    """
    d = np.asarray(cycles, float) - np.asarray(ref, float)
    return float(np.sqrt(np.mean(d ** 2)))


def gait_profile_score(gvs: np.ndarray) -> float:
    """GPS: the RMS of Gait Variable Scores.

    Parameters
    ----------
    gvs : (m,) ndarray
        The GVS that make it, deg.

    Returns
    -------
    float
        sqrt(mean of GVS^2), deg (Baker et al. 2009).
    """
    g = np.asarray(gvs, float)
    return float(np.sqrt(np.mean(g ** 2)))


def scores(curves: pd.DataFrame, ref: pd.DataFrame) -> pd.DataFrame:
    """One walk's (or subject's) GVS per side and variable and its GPS, against a reference.

    Following Baker et al. (2009): the left GPS over the nine variables (the pelvis scored on
    left cycles), the right over the six sided ones, the overall GPS over all fifteen. A
    variable the walk or the reference lacks is left out of the GPS, and the row says how many
    variables it has.

    Parameters
    ----------
    curves : pandas.DataFrame
        ``baker_variables`` rows of the walk: ``side``, ``variable``, ``pct``, ``deg``, one curve per
        cycle (``cycle`` and, across captures, ``capture_id`` tell them apart).
    ref : pandas.DataFrame
        ``reference`` rows: ``variable``, ``pct``, ``mean_deg``.

    Returns
    -------
    pandas.DataFrame
        ``side`` (left | right | overall), ``variable`` (a name of ``VARIABLES``, or "GPS"),
        ``score_deg``, ``cycles`` (cycles scored: a side's most; overall, both sides'),
        ``variables`` (GVS in a GPS; 1 for a GVS).
    """
    keys = [k for k in ("capture_id", "cycle") if k in curves]
    mean = ref.pivot(index="variable", columns="pct", values="mean_deg").reindex(columns=POINTS)
    rows, used = [], {"left": [], "right": []}
    for side in ("left", "right"):
        mine = curves[curves["side"] == side]
        for name, _, _ in VARIABLES:
            if side == "right" and name in PELVIS:
                continue
            c = mine[mine["variable"] == name]
            if c.empty or name not in mean.index or mean.loc[name].isna().any():
                continue
            wide = c.pivot_table(index=keys, columns="pct", values="deg").reindex(columns=POINTS).dropna()
            if wide.empty:
                continue
            g = gait_variable_score(wide.to_numpy(), mean.loc[name].to_numpy())
            used[side].append(g)
            rows.append({"side": side, "variable": name, "score_deg": g, "cycles": len(wide), "variables": 1})
    n = {side: max((r["cycles"] for r in rows if r["side"] == side), default=0) for side in used}
    for side, g, k in (("left", used["left"], n["left"]), ("right", used["right"], n["right"]),
                       ("overall", used["left"] + used["right"], n["left"] + n["right"])):
        if g:
            rows.append({"side": side, "variable": "GPS", "score_deg": gait_profile_score(g), "cycles": k,
                         "variables": len(g)})
    return pd.DataFrame(rows, columns=["side", "variable", "score_deg", "cycles", "variables"])
