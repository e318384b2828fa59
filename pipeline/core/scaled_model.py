"""The fitted digital human against OpenSim's scaled model of the same subject: segment masses,
segment lengths and the hip, knee and ankle centres, as ``validation`` rows (``reference =
'opensim'``).

OpenSim's bodies are grouped into gaitware's segments by name: ``pelvis``; ``femur`` the thigh;
``tibia`` (with a ``patella`` or ``fibula``) the shank; ``talus``, ``calcn`` and ``toes`` the
foot; every other body (gait2354's ``torso`` is head, arms and trunk) the upper body. Lengths are
between joint centres with every coordinate at zero (the straight leg). A joint centre is
compared in our parent segment's frame (the hip in the pelvis's, the knee in the thigh's, the
ankle in the shank's) after OpenSim's parent body is laid onto it by the markers both models
carry on it (least squares, Kabsch 1976), so the two models' frame conventions do not enter.
"""
from __future__ import annotations

import re

import numpy as np
import pandas as pd

from pipeline.body.sides import LETTERS
from pipeline.core.ik import kabsch
from pipeline.core.joint_angles import comparison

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
    """One ``validation`` row of a model's number: ``joint_angles.comparison`` of one frame."""
    return comparison(cid, quantity, joint, dof, None, reference_output, pd.Series([float(ours)]),
                      pd.Series([float(theirs)]), units, min_frames=1, phase="model", reference="opensim")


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
        pelvis's ``hip_width``), ``joint_centre`` (m; each hip, knee and ankle centre's x
        anterior, y superior, z right in our parent segment's frame). ``rms`` = ``max_abs`` =
        the difference's size, ``mean_diff`` = ours - OpenSim's, ``n_frames`` = 1.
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
    ours_hip = {s: _placement(seg, f"thigh_{s}") for s in LETTERS if f"thigh_{s}" in seg.index}
    hips = {k: v for k, v in hips.items() if k in ours_hip}
    if len(hips) == 2:
        rows.append(_row(cid, "segment_length", "pelvis", "hip_width", np.linalg.norm(ours_hip["r"] - ours_hip["l"]),
                         np.linalg.norm(hips["r"][1] - hips["l"][1]), "m", f"{source}: {hips['l'][0]} to {hips['r'][0]}"))
    rows += _joint_centres(cid, seg, residuals, model, source, notes)
    return pd.DataFrame(rows), notes


CENTRES = (("hip", "pelvis", "thigh"), ("knee", "thigh", "shank"), ("ankle", "shank", "foot"))


def _placement(seg: pd.DataFrame, segment: str) -> np.ndarray:
    return seg.loc[segment, ["joint_x_m", "joint_y_m", "joint_z_m"]].to_numpy(float)


def _joint_centres(cid, seg, residuals, model, source, notes) -> list[dict]:
    """Hip, knee and ankle centres in our parent segment's frame, OpenSim's parent body laid onto
    it by the markers both carry on it."""
    rows, laid, unlaid = [], {}, {}
    for joint, parent, child in CENTRES:
        for s in LETTERS:
            ours_parent = parent if parent == "pelvis" else f"{parent}_{s}"
            found = _joint(model, child, s)
            why = (f"our body has no {child}_{s}" if f"{child}_{s}" not in seg.index
                   else f"no single joint into its {child}_{s}" if found is None
                   else f"{found[0]}'s translation is a function not read" if found[1]["in_parent_m"] is None
                   else f"{found[0]}'s parent {found[1]['parent']} is not our {ours_parent}"
                   if segment_of(found[1]["parent"]) != ours_parent else None)
            if why:
                notes.append(f"{source}: no {joint}_{s} centre ({why})")
                continue
            name, j = found
            if j["parent"] not in laid:
                laid[j["parent"]] = _laid_onto(residuals, model, j["parent"], ours_parent)
            fit = laid[j["parent"]]
            if isinstance(fit, str):
                unlaid.setdefault(fit, []).append(f"{joint}_{s}")
                continue
            r, t, common, left = fit
            theirs = r @ np.asarray(j["in_parent_m"]) + t
            ours = _placement(seg, f"{child}_{s}")
            for k, axis in enumerate("xyz"):
                rows.append(_row(cid, "joint_centre", f"{joint}_{s}", axis, ours[k], theirs[k], "m",
                                 f"{source}: {name}, its {j['parent']} laid onto our {ours_parent} by "
                                 f"{', '.join(common)} ({1e3 * left:.1f} mm RMS)"))
    notes += [f"{source}: no {', '.join(joints)} centre{'s' if len(joints) > 1 else ''} ({why})" for why, joints in unlaid.items()]
    return rows


def _laid_onto(residuals, model, body: str, segment: str):
    """(R, t, markers, RMS m) laying OpenSim's ``body`` onto our ``segment`` by the markers both
    carry on them; why not, as text, where they are too few or in a line."""
    ours = residuals[residuals["segment"] == segment].set_index("marker")
    common = sorted(m for m, v in model["markers"].items() if v["body"] == body and m in ours.index)
    if len(common) < MIN_MARKERS:
        return f"{len(common)} markers on its {body} and our {segment} in both models, {MIN_MARKERS} needed"
    src = np.array([model["markers"][m]["location_m"] for m in common])
    dst = ours.loc[common, ["offset_x_m", "offset_y_m", "offset_z_m"]].to_numpy(float)
    if np.linalg.matrix_rank(src - src.mean(0), tol=1e-3) < 2:
        return f"the markers {', '.join(common)} on its {body} are in a line"
    r, t = kabsch(src, dst)
    return r, t, common, float(np.sqrt(np.mean(np.sum((src @ r.T + t - dst) ** 2, axis=1))))
