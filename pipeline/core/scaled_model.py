"""The fitted digital human against OpenSim's scaled model of the same subject: segment masses,
segment lengths and the hip joint centres, as ``validation`` rows (``reference = 'opensim'``).

OpenSim's bodies are grouped into gaitware's segments by name: ``pelvis``; ``femur`` the thigh;
``tibia`` (with a ``patella`` or ``fibula``) the shank; ``talus``, ``calcn`` and ``toes`` the
foot; every other body (gait2354's ``torso`` is head, arms and trunk) the upper body. Lengths are
between joint centres with every coordinate at zero (the straight leg). The hip centres are
compared in our pelvis frame after the OpenSim pelvis is laid onto ours by the pelvis markers
both models carry (least squares, Kabsch 1976), so the two pelvis frames' conventions do not
enter.
"""
from __future__ import annotations

import re

import numpy as np
import pandas as pd

from pipeline.body.sides import LETTERS
from pipeline.core.ik import kabsch

UPPER_BODY = ("torso", "head", "upper_arm", "forearm", "hand")
LEG_BODIES = {"thigh": ("femur",), "shank": ("tibia", "patella", "fibula"), "foot": ("talus", "calcn", "toes", "foot")}
MIN_MARKERS = 3


def segment_of(body: str) -> str:
    """The gaitware segment an OpenSim body belongs to.

    Parameters
    ----------
    body : str
        An OpenSim body's name (``femur_r``).

    Returns
    -------
    str
        ``pelvis``, ``thigh_r``/``shank_r``/``foot_r`` (and ``_l``) or ``upper_body``.
    """
    name = body.lower()
    if name.startswith("pelvis"):
        return "pelvis"
    side = re.search(r"_([lr])(?:$|_)", name)
    for seg, stems in LEG_BODIES.items():
        if side and name.startswith(stems):
            return f"{seg}_{side.group(1)}"
    return "upper_body"


def _ours_segment(segment: str) -> str:
    return "upper_body" if segment.startswith(UPPER_BODY) else segment


def _row(cid, quantity, joint, dof, ours, theirs, units, reference_output) -> dict:
    d = float(ours) - float(theirs)
    return {"capture_id": cid, "quantity": quantity, "joint": joint, "dof": dof, "plane": None,
            "reference": "opensim", "reference_output": reference_output, "rms": abs(d), "max_abs": abs(d),
            "mean_diff": d, "corr": np.nan, "n_frames": 1, "units": units, "phase": "model",
            "ours_mean": float(ours), "reference_mean": float(theirs)}


def _joint(model: dict, group: str, side: str) -> tuple[str, dict] | None:
    """The joint into a leg segment from outside it: of its first body that has one (the knee
    into the tibia, not the patella's)."""
    seg = f"{group}_{side}"
    into = [(n, j) for n, j in model["joints"].items()
            if segment_of(j["child"]) == seg and segment_of(j["parent"]) != seg]
    for stem in LEG_BODIES[group]:
        hits = [(n, j) for n, j in into if j["child"].lower().startswith(stem)]
        if hits:
            return hits[0] if len(hits) == 1 else None
    return None


def segment_validation(cid: str, segments: pd.DataFrame, residuals: pd.DataFrame, model: dict,
                       source: str) -> tuple[pd.DataFrame, list[str]]:
    """Our fitted segments against an OpenSim model of the same subject (``io.osim_model``).

    Parameters
    ----------
    cid : str
        The static capture both were fitted on (the rows' ``capture_id``).
    segments : pandas.DataFrame
        Our ``segments`` rows of the subject (``de_leva`` masses).
    residuals : pandas.DataFrame
        Our ``fit_residuals`` rows: each marker's offset in its segment, m.
    model : dict
        ``pipeline.io.osim_model.read_model`` of OpenSim's scaled model.
    source : str
        The model file, named in ``reference_output``.

    Returns
    -------
    rows : pandas.DataFrame
        ``validation`` rows, ``phase = 'model'``: quantity ``segment_mass`` (kg) per segment and
        the whole body, ``segment_length`` (m; the thigh and shank between joint centres, the
        pelvis's ``hip_width``), ``joint_centre`` (m; each hip centre's x anterior, y superior,
        z right in our pelvis frame). ``rms`` = ``max_abs`` = the difference's size,
        ``mean_diff`` = ours - OpenSim's, ``n_frames`` = 1.
    notes : list of str
        What could not be compared, and why.
    """
    seg = segments.set_index("segment")
    rows, notes = [], []
    ours_mass = seg["mass_kg"].groupby(lambda s: _ours_segment(s)).sum()
    groups: dict[str, list[str]] = {}
    for body in model["bodies"]:
        groups.setdefault(segment_of(body), []).append(body)
    for group, bodies in sorted(groups.items()):
        theirs = sum(model["bodies"][b]["mass_kg"] for b in bodies)
        if group in ours_mass.index and theirs > 0:
            rows.append(_row(cid, "segment_mass", group, "mass", ours_mass[group], theirs, "kg", f"{source}: {'+'.join(bodies)}"))
    rows.append(_row(cid, "segment_mass", "body", "mass", ours_mass.sum(),
                     sum(b["mass_kg"] for b in model["bodies"].values()), "kg", f"{source}: every body"))
    hips = {}
    for s in LETTERS:
        hip, knee, ankle = _joint(model, "thigh", s), _joint(model, "shank", s), _joint(model, "foot", s)
        if hip and hip[1]["in_parent_m"] is not None and segment_of(hip[1]["parent"]) == "pelvis":
            hips[s] = (hip[0], np.array(hip[1]["in_parent_m"]))
        for name, upper, lower in (("thigh", hip, knee), ("shank", knee, ankle)):
            why = (f"our body has no {name}_{s}" if f"{name}_{s}" not in seg.index
                   else "its joints at either end are not found" if upper is None or lower is None
                   or lower[1]["parent"] != upper[1]["child"]
                   else f"{lower[0]}'s translation is a function not read" if lower[1]["in_parent_m"] is None else None)
            if why:
                notes.append(f"{source}: no {name}_{s} length ({why})")
                continue
            theirs = np.linalg.norm(np.subtract(lower[1]["in_parent_m"], upper[1]["in_child_m"]))
            rows.append(_row(cid, "segment_length", f"{name}_{s}", "length", seg.loc[f"{name}_{s}", "length_m"], theirs, "m",
                             f"{source}: {upper[0]} to {lower[0]}"))
    ours_hip = {s: seg.loc[f"thigh_{s}", ["joint_x_m", "joint_y_m", "joint_z_m"]].to_numpy(float)
                for s in LETTERS if f"thigh_{s}" in seg.index}
    hips = {k: v for k, v in hips.items() if k in ours_hip}
    if len(hips) == 2:
        rows.append(_row(cid, "segment_length", "pelvis", "hip_width", np.linalg.norm(ours_hip["r"] - ours_hip["l"]),
                         np.linalg.norm(hips["r"][1] - hips["l"][1]), "m", f"{source}: {hips['l'][0]} to {hips['r'][0]}"))
    rows += _hip_centres(cid, residuals, model, hips, ours_hip, source, notes)
    return pd.DataFrame(rows), notes


def _hip_centres(cid, residuals, model, hips, ours_hip, source, notes) -> list[dict]:
    pelvis_body = next((b for b in model["bodies"] if segment_of(b) == "pelvis"), None)
    ours = residuals[residuals["segment"] == "pelvis"].set_index("marker")
    common = sorted(m for m, v in model["markers"].items() if v["body"] == pelvis_body and m in ours.index)
    if not hips:
        notes.append(f"{source}: hip centres not compared (no hip joint from the pelvis whose centre is read, "
                     "or our body has no thigh)")
        return []
    if len(common) < MIN_MARKERS:
        notes.append(f"{source}: hip centres not compared ({len(common)} pelvis markers in both models, "
                     f"{MIN_MARKERS} needed)")
        return []
    src = np.array([model["markers"][m]["location_m"] for m in common])
    dst = ours.loc[common, ["offset_x_m", "offset_y_m", "offset_z_m"]].to_numpy(float)
    if np.linalg.matrix_rank(src - src.mean(0), tol=1e-3) < 2:
        notes.append(f"{source}: hip centres not compared (the pelvis markers {', '.join(common)} are in a line)")
        return []
    r, t = kabsch(src, dst)
    left = float(np.sqrt(np.mean(np.sum((src @ r.T + t - dst) ** 2, axis=1))))
    rows = []
    for s, (name, centre) in sorted(hips.items()):
        theirs = r @ centre + t
        for k, axis in enumerate("xyz"):
            rows.append(_row(cid, "joint_centre", f"hip_{s}", axis, ours_hip[s][k], theirs[k], "m",
                             f"{source}: {name}, its pelvis laid onto ours by {', '.join(common)} "
                             f"({1e3 * left:.1f} mm RMS)"))
    return rows
