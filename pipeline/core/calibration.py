"""Static calibration of the digital human: joint centres, segment frames, lengths and marker
offsets from a standing trial. Pure: arrays and a marker set in, a :class:`human.Body` out.

Joint centres (each function in :mod:`pipeline.body.landmarks` cites its source):
- hip: Davis et al. (1991) as in Plug-in Gait (needs a leg length), or Harrington et al. (2007);
- knee, ankle: midpoint of the epicondyle / malleolus markers when both sides are marked, else
  Plug-in Gait's chord function from the lateral marker, its wand (a knee alignment device's
  KAX where the static has one, for the knee and the ankle) and the measured width
  (the elbow: along the flexion axis, the normal of the arm's plane); wrist: midpoint of the
  styloid (wrist bar) markers, moved toward the palm by half the wrist thickness when measured;
- shoulder: a glenohumeral marker, else 17 % of the bi-acromial width below the acromion
  (Rab, Petuskey & Bagley 2002, Gait Posture 15:113-119);
- lumbar joint: at de Leva's (1996) omphalion level, 27.4 % of the way from the mid-hip point to
  the neck (his mean male pelvis : pelvis + torso length ratio, 145.7 / 531.9 mm), and where
  markers place the trunk, as deep behind the mid-ASIS as OpenSim's gait models put their back
  joint (Anderson & Pandy 1999 on Delp et al. 1990's pelvis), in inter-ASIS widths as OpenSim's
  ScaleTool scales that pelvis (``LUMBAR_DEPTH``). The trunk's long axis, de Leva length and
  inertia still run from the omphalion itself: the joint is the trunk's pivot, the spine behind
  his landmark line. Without trunk markers the joint stays on that line, straight above the hip
  centres (no marker sees its pivot);
- neck: midpoint of C7 and the jugular notch, else of the acromions; vertex: a head-top marker,
  else the head markers' centroid raised to the stature in a standing trial, else 0.09 m above
  it.
Segments the markers cannot give take their length from stature (Winter 2009, Fig. 4.1).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.body import landmarks as lm
from pipeline.body.human import Body, Definition, Segment, load_definition, segment_inertias
from pipeline.body.markersets import MarkerSet

LUMBAR_FRACTION = 145.7 / 531.9
# How far OpenSim's gait2354 / gait2392 back joint, (-0.1007, 0.0815, 0) m in their pelvis, sits
# behind their generic markers' mid-ASIS (0.02, 0.03, 0) along lm.pelvis_frame(L.ASIS, R.ASIS,
# V.Sacral)'s x, in their inter-ASIS widths (0.256 m). On the shared captures with trunk markers,
# the rigid trunk fits them closer pivoting that deep (docs/opensim.md).
LUMBAR_DEPTH = 0.4819
RAB_SHOULDER = 0.17
HEAD_TOP_ABOVE_MARKERS_M = 0.09
SIDE = {"left": ("l", -1.0), "right": ("r", 1.0)}


class CalibrationError(ValueError):
    """The static trial cannot give a body.

    A landmark or a measurement is missing, or the body mass is missing or out of range.
    """


@dataclass
class SubjectInfo:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """What the file or the user says about the subject.

    SI units; None when unknown. Sides are ``"left"`` and ``"right"``.

    Parameters
    ----------
    body_mass_kg : float
        Body mass, kg (10-400 kg for ``calibrate``).
    sex : str, optional
        ``"M"`` or ``"F"``, for de Leva's tables (default ``"M"``).
    height_m : float or None, optional
        Stature, m; None: estimated from the markers.
    leg_length_m : dict, optional
        Side -> leg length, m (Plug-in Gait LLegLength, RLegLength), for the Davis hip.
    widths_m : dict, optional
        (joint, side) -> width, m: knee, ankle, elbow (and wrist, for the wrist centre).
    asis_trochanter_m : dict, optional
        Side -> ASIS-trochanter distance, m, for the Davis hip (estimated from the leg length
        when absent).
    inter_asis_m : float or None, optional
        Distance between the ASIS, m; None: from the markers.
    thigh_rotation_rad : dict, optional
        Side -> Plug-in Gait's KAD thigh offset (PROCESSING:LThighRotation), rad.
    flat_foot : bool, optional
        The foot's long axis is level in the static (Plug-in Gait's option); default False.
    marker_radius_m : float, optional
        Marker radius, m (default ``landmarks.MARKER_RADIUS_M``, 0.007 m: Plug-in Gait's, for
        14 mm markers).
    """
    body_mass_kg: float
    sex: str = "M"
    height_m: float | None = None
    leg_length_m: dict = field(default_factory=dict)       # side -> m (Plug-in Gait LLegLength)
    widths_m: dict = field(default_factory=dict)           # (joint, side) -> m: knee, ankle, elbow
    asis_trochanter_m: dict = field(default_factory=dict)  # side -> m
    inter_asis_m: float | None = None
    thigh_rotation_rad: dict = field(default_factory=dict)   # side -> Plug-in Gait's KAD thigh offset
    flat_foot: bool = False   # the foot's long axis is level in the static (Plug-in Gait's option)
    marker_radius_m: float = lm.MARKER_RADIUS_M


@dataclass
class Calibration:  # dataclass fields as Parameters: numpydoc ignore=PR02
    """A subject's body fitted to a static trial.

    Its segments, joint centres over the static frames (m), marker residuals and what the fit
    warns of. Sides are ``"left"`` and ``"right"``.

    Parameters
    ----------
    body : human.Body
        The fitted digital human.
    centres : dict
        Name -> (n, 3) ndarray: joint centres and landmarks (``hip_l``, ``knee_r``, ``midh``,
        ``lumbar``, ``omphalion``, ``neck``, ``vertex``, ...), lab positions over the static frames, m.
    residuals : list of dict
        One per marker: ``marker``, ``segment``, ``offset`` ((3,) in the segment frame, m),
        ``rms_m`` and ``max_m`` (residual over the static, m).
    leg_length_m : dict
        Side -> ASIS marker to medial malleolus skin, the tape taut over the knee (Plug-in Gait's
        leg length), m.
    warnings : list of str
        What the fit warns of.
    shoulder_shift_m : dict, optional
        Side -> (3,) ndarray, how far the walk moved the shoulder centre, m
        (``walking_shoulders``); empty by default.
    standing_com_shift_m : (2,) ndarray or None, optional
        How far the trunk moved the body's centre of mass horizontally, m
        (``standing_trunk_com``); None by default.
    """
    body: Body
    centres: dict            # name -> (n, 3) lab positions over the static frames
    residuals: list          # dicts: marker, segment, offset, rms, max
    leg_length_m: dict       # side -> ASIS marker to medial malleolus skin, the tape taut over the knee (Plug-in Gait's leg length)
    warnings: list
    shoulder_shift_m: dict = field(default_factory=dict)   # side -> (3,) m the walk moved it (walking_shoulders)
    standing_com_shift_m: np.ndarray | None = None         # (2,) m the trunk moved the body's CoM (standing_trunk_com)


def _median(a):
    return np.nanmedian(a, axis=0)


class _Roles:
    def __init__(self, markers: dict, ms: MarkerSet):
        self.m, self.ms = markers, ms

    def get(self, role, side=None):
        labs = self.ms.labels(role, side) if role in self.ms.roles else []
        if not labs or any(lab not in self.m for lab in labs):
            return None
        return np.mean([self.m[lab] for lab in labs], axis=0)

    def need(self, role, side=None, why=""):
        v = self.get(role, side)
        if v is None:
            raise CalibrationError(f"no {role} marker ({', '.join(self.ms.labels(role, side))}){why}")
        return v


def calibrate(markers: dict, ms: MarkerSet, info: SubjectInfo, subject_id: str,  # noqa: PLR0915 - the fit's steps in the order the method note gives them
              definition: Definition | None = None, de_leva: dict | None = None) -> Calibration:
    """Fit a subject's body to a static trial.

    Joint centres, segment frames, lengths and marker offsets come from the markers by the
    methods the module's docstring lists; segments the markers cannot give take their length
    from stature, and the segments' inertia is de Leva's (1996).

    Parameters
    ----------
    markers : dict
        Label -> (frames, 3) ndarray: the static's marker positions in the lab, m, labelled as
        the marker set spells them.
    ms : MarkerSet
        The subject's marker set (roles, hip method, assumed widths).
    info : SubjectInfo
        What the file or the user says about the subject.
    subject_id : str
        The subject.
    definition : Definition or None, optional
        The digital human's segments and joints; ``load_definition()`` when None.
    de_leva : dict or None, optional
        De Leva's table, (segment, sex) -> row; ``anthropometry.read_de_leva()`` when None.

    Returns
    -------
    Calibration
        The body, its joint centres over the static, marker residuals, leg lengths and warnings.

    Raises
    ------
    CalibrationError
        When the body mass is missing or out of range (10-400 kg), or a landmark or
        measurement the fit needs is missing.

    References
    ----------
    .. [1] Davis et al. (1991), the hip centre as in Plug-in Gait.
    .. [2] Harrington et al. (2007), the hip centre from the pelvis markers.
    .. [3] Rab, Petuskey & Bagley 2002, Gait Posture 15:113-119, the shoulder centre.
    .. [4] de Leva 1996, the lumbar joint's level and the segments' inertia; Anderson & Pandy
       1999 (OpenSim's gait2354 / gait2392 back joint), its depth behind the ASIS.
    .. [5] Winter 2009, Fig. 4.1, segment lengths from stature.
    """
    from pipeline.body.anthropometry import read_de_leva
    definition = definition or load_definition()
    de_leva = de_leva or read_de_leva()
    if info.body_mass_kg is None or not np.isfinite(info.body_mass_kg) or not 10 <= info.body_mass_kg <= 400:
        raise CalibrationError(f"body mass {info.body_mass_kg} kg is missing or out of range (10-400 kg)")
    r = _Roles(markers, ms)
    mm = info.marker_radius_m
    warn: list[str] = []
    c: dict[str, np.ndarray] = {}

    lasi, rasi = r.need("asis", "left"), r.need("asis", "right")
    psis = [r.get("psis", s) for s in ("left", "right")]
    posterior = lm.midpoint(*psis) if all(p is not None for p in psis) else r.need("sacrum", why=" or PSIS pair")
    o_asis, Rp = lm.pelvis_frame(lasi, rasi, posterior)
    width = float(np.nanmedian(lm.distance(lasi, rasi)))
    if info.inter_asis_m:
        width = info.inter_asis_m
    legs = [info.leg_length_m.get(s) for s in ("left", "right")]
    if ms.hip == "davis" and not all(legs):
        warn.append("no leg lengths (PROCESSING:LLegLength, RLegLength) for the Davis hip regression: hip "
                    "centres by Harrington et al. (2007) from the pelvis markers")
    if ms.hip == "davis" and all(legs):
        leg = float(np.mean(legs))
        hips = (lm.hip_davis(width, leg, info.asis_trochanter_m.get("left"), mm)[0],
                lm.hip_davis(width, leg, info.asis_trochanter_m.get("right"), mm)[1])
    else:
        depth = float(np.nanmedian(lm.distance(o_asis, posterior)))
        hips = lm.hip_harrington(width, depth)
    c["hip_l"] = lm.to_lab(o_asis, Rp, hips[0])
    c["hip_r"] = lm.to_lab(o_asis, Rp, hips[1])
    midh = c["midh"] = lm.midpoint(c["hip_l"], c["hip_r"])

    for side, (s, _) in SIDE.items():
        c[f"knee_{s}"] = _distal_centre(r, "knee", side, c[f"hip_{s}"], c["hip_r" if s == "l" else "hip_l"],
                                        info, mm, "thigh")
    for side, (s, _) in SIDE.items():
        c[f"ankle_{s}"] = _distal_centre(r, "ankle", side, c[f"knee_{s}"], c["knee_r" if s == "l" else "knee_l"],
                                         info, mm, "tibia")
        c[f"heel_{s}"] = r.need("heel", side)
        c[f"toe_{s}"] = r.need("toe", side)

    neck = None
    c7, clav = r.get("c7"), r.get("clav")
    sho = {s: r.get("shoulder", side) for side, (s, _) in SIDE.items()}
    if c7 is not None and clav is not None:
        neck = lm.midpoint(c7, clav)
    elif sho["l"] is not None and sho["r"] is not None:
        neck = lm.midpoint(sho["l"], sho["r"])
    if neck is not None:
        c["omphalion"] = midh + LUMBAR_FRACTION * (neck - midh)
        pivot = lm.to_local(o_asis, Rp, c["omphalion"])
        pivot[:, 0] = -LUMBAR_DEPTH * width
        c["lumbar"] = lm.to_lab(o_asis, Rp, pivot)
        c["neck"] = neck
    height = info.height_m
    floor_z = float(np.nanmin([np.nanmedian(c[f"{k}_{s}"][:, 2]) for k in ("heel", "toe") for s in "lr"])) - mm

    frames: dict[str, tuple[np.ndarray, np.ndarray]] = {"pelvis": (midh, Rp)}
    z_pelvis = Rp[:, :, 2]
    for side, (s, sign) in SIDE.items():
        hjc, kjc, ajc = c[f"hip_{s}"], c[f"knee_{s}"], c[f"ankle_{s}"]
        klat, alat = r.get("knee_lat", side), r.get("ankle_lat", side)
        Rth = lm.frame_from_axes(hjc - kjc, sign * (klat - kjc) if klat is not None else z_pelvis)
        off = info.thigh_rotation_rad.get(side)
        if off:
            # the knee axis as Plug-in Gait's knee alignment device measured it (PROCESSING:
            # LThighRotation, rad), not the thigh wand's: a turn about the thigh's long axis
            # (sign checked on the KAD fixtures: marker RMS 11.7 -> 9.2 mm)
            c_, s_ = np.cos(sign * off), np.sin(sign * off)
            Rth = Rth @ np.array([[c_, 0, s_], [0, 1, 0], [-s_, 0, c_]])
        frames[f"thigh_{s}"] = (hjc, Rth)
        Rs = lm.frame_from_axes(kjc - ajc, sign * (alat - ajc) if alat is not None else z_pelvis)
        frames[f"shank_{s}"] = (kjc, Rs)
        fwd = c[f"toe_{s}"] - c[f"heel_{s}"]
        if info.flat_foot:   # Plug-in Gait's "foot flat" option: the sole level in the static
            fwd = fwd * np.array([1.0, 1.0, 0.0])
        fwd = lm.unit(fwd)
        y = lm.unit(np.cross(Rs[:, :, 2], fwd))
        frames[f"foot_{s}"] = (ajc, np.stack([fwd, y, np.cross(fwd, y)], axis=-1))

    if neck is not None:
        Rt = lm.frame_from_axes(c["neck"] - c["omphalion"], z_pelvis)
        frames["torso"] = (c["lumbar"], Rt)
        head, top = r.get("head"), r.get("head_top")
        if top is not None:
            c["vertex"] = top
        elif head is not None and height:
            c["vertex"] = np.column_stack([head[:, :2], np.full(len(head), floor_z + height)])
        elif head is not None:
            c["vertex"] = head + HEAD_TOP_ABOVE_MARKERS_M * Rt[:, :, 1]
            warn.append(f"no stature and no head-top marker: vertex put {HEAD_TOP_ABOVE_MARKERS_M} m above the head markers")
        if "vertex" in c:
            hl = r.get("head_left")
            z_head = (head - hl) if (head is not None and hl is not None) else Rt[:, :, 2]
            frames["head"] = (c["neck"], lm.frame_from_axes(c["vertex"] - c["neck"], z_head))
        if sho["l"] is not None and sho["r"] is not None:
            biacromial = float(np.nanmedian(lm.distance(sho["l"], sho["r"])))
            for side, (s, sign) in SIDE.items():
                gh = r.get("gh", side)
                c[f"shoulder_{s}"] = gh if gh is not None else sho[s] - RAB_SHOULDER * biacromial * Rt[:, :, 1]
                wrist = r.get("wrist", side)
                if wrist is None:
                    continue
                elbow = _distal_centre(r, "elbow", side, c[f"shoulder_{s}"], c["neck"], info, mm, None,
                                       wand=wrist, assumed=ms.assumed_widths_m, warn=warn)
                if elbow is None:
                    continue
                rad, uln, ww = r.get("wrist_lat", side), r.get("wrist_med", side), info.widths_m.get(("wrist", side))
                if ww and rad is not None and uln is not None:
                    wrist = lm.wrist_centre(rad, uln, elbow, ww / 2 + mm, sign)
                c[f"elbow_{s}"], c[f"wrist_{s}"] = elbow, wrist
                elat, wlat = r.get("elbow_lat", side), r.get("wrist_lat", side)
                frames[f"upper_arm_{s}"] = (c[f"shoulder_{s}"], lm.frame_from_axes(
                    c[f"shoulder_{s}"] - elbow, sign * (elat - elbow) if elat is not None else Rt[:, :, 2]))
                Rf = lm.frame_from_axes(elbow - wrist, sign * (wlat - wrist) if wlat is not None else Rt[:, :, 2])
                frames[f"forearm_{s}"] = (elbow, Rf)
                hand = r.get("hand_end", side)
                if hand is not None:
                    c[f"hand_end_{s}"] = hand
                    frames[f"hand_{s}"] = (wrist, lm.frame_from_axes(wrist - hand, Rf[:, :, 2]))

    if not height:
        if "vertex" in c:
            height = float(np.nanmedian(c["vertex"][:, 2])) - floor_z
        else:
            height = float(np.nanmedian(midh[:, 2]) - floor_z) / 0.530   # hip height, Winter Fig. 4.1
        warn.append(f"stature not given: estimated {height:.3f} m from the markers")

    lengths, source = {}, {}
    for name, seg in definition.segments.items():
        a, b = _endpoints(name, seg, c)
        if a in c and b in c:
            lengths[name], source[name] = float(np.nanmedian(lm.distance(c[a], c[b]))), "markers"
        else:
            lengths[name], source[name] = seg["stature_fraction"] * height, "stature"

    # the trunk's de Leva origin (its omphalion level) in its frame, whose origin is the joint
    trunk_base = _median(lm.to_local(*frames["torso"], c["omphalion"])) if "torso" in frames else np.zeros(3)
    placements = _placements(definition, frames, c, lengths, height, trunk_base)
    foot_line, sole = {}, {}
    for side, (s, _) in SIDE.items():
        o, R = frames[f"foot_{s}"]
        heel, toe = _median(lm.to_local(o, R, c[f"heel_{s}"])), _median(lm.to_local(o, R, c[f"toe_{s}"]))
        foot_line[f"foot_{s}"] = (heel, toe)
        floor = lambda p: np.column_stack([p[:, :2], np.full(len(p), floor_z)])
        sole[f"foot_{s}"] = {"heel": _median(lm.to_local(o, R, floor(c[f"heel_{s}"]))),
                             "toe": _median(lm.to_local(o, R, floor(c[f"toe_{s}"])))}
    inertial = segment_inertias(info.body_mass_kg, lengths, info.sex, definition, de_leva, foot_line)
    m, com, inertia = inertial["torso"]
    inertial["torso"] = (m, com + trunk_base, inertia)
    segments = {n: Segment(n, lengths[n], *inertial[n], source[n]) for n in definition.segments}

    offsets, residuals = {}, []
    for seg, side, label in ms.segment_markers(set(markers)):
        name = seg + (f"_{SIDE[side][0]}" if definition.segments.get(seg + "_l") else "")
        if name not in frames:
            continue
        o, R = frames[name]
        local = lm.to_local(o, R, markers[label])
        off = _median(local)
        if not np.all(np.isfinite(off)):
            continue
        err = lm.distance(lm.to_lab(o, R, off), markers[label])
        offsets[label] = (name, off)
        residuals.append({"marker": label, "segment": name, "offset": off,
                          "rms_m": float(np.sqrt(np.nanmean(err ** 2))), "max_m": float(np.nanmax(err))})
    offsets.update(_centroid_markers(ms, offsets))

    body = Body(subject_id, info.sex, float(info.body_mass_kg), float(height), segments, placements,
                markers=offsets, sole=sole, frame_rotations=_frame_rotations(definition, frames))
    legs = {}
    for side, (s, _) in SIDE.items():
        alat = r.get("ankle_lat", side)
        mmal = r.get("ankle_med", side)
        if mmal is None:   # the medial skin: the ankle width beyond the lateral marker's base
            mmal = lm.offset_toward(alat, c[f"ankle_{s}"], 2 * float(np.nanmedian(lm.distance(alat, c[f"ankle_{s}"]))) - mm)
        legs[side] = float(np.nanmedian(lm.distance(lasi if s == "l" else rasi, mmal)))
    return Calibration(body, c, residuals, legs, warn)


TRUNK_ROLES = ("c7", "t10", "clav", "strn")   # on the thorax (RBAK rides on the scapula)
MIN_WALKING_FRAMES = 20


def walking_shoulders(body: Body, ms: MarkerSet, trials: list[dict]) -> tuple[Body, dict]:
    """Move the body's shoulder centres to where they sit while walking.

    Plug-in Gait puts the shoulder centre below the acromion marker, which rides on the scapula;
    a static with the arms held out lifts it (1.4-3.1 cm on the Plug-in Gait fixtures), and a
    fixed shoulder then leaves the elbow that far from its marker all walk long. So each shoulder
    centre, and its acromion marker, move by the acromion's median place in the trunk frame
    over the dynamic ``trials``: the trunk posed in each frame by a rigid fit (Kabsch) of its
    own markers (``TRUNK_ROLES``; at least three on the torso, else the body is returned as it
    is). A side moves only with a single acromion marker seen in at least
    ``MIN_WALKING_FRAMES`` frames.

    Parameters
    ----------
    body : human.Body
        The calibrated body.
    ms : MarkerSet
        The subject's marker set.
    trials : list of dict
        The dynamic trials, each label -> (n, 3) ndarray of lab positions, m, labelled as the
        marker set spells them (the fit stage gives the subject's first walk).

    Returns
    -------
    body : human.Body
        The body with its shoulder placements and acromion marker offsets moved.
    shifts : dict
        Side -> (3,) ndarray, the shift in the trunk frame, m (sides without enough frames:
        none).
    """
    from dataclasses import replace

    from pipeline.core.ik import kabsch
    trunk = [lab for role in TRUNK_ROLES for lab in ms.labels(role, None)
             if body.markers.get(lab, ("",))[0] == "torso"]
    if len(trunk) < 3:
        return body, {}
    local = np.array([body.markers[lab][1] for lab in trunk])
    seen = {side: [] for side in SIDE}
    for arrays in trials:
        if not all(lab in arrays for lab in trunk):
            continue
        W = np.stack([arrays[lab] for lab in trunk], axis=1)
        ok = np.isfinite(W).all(axis=(1, 2))
        if not ok.any():
            continue
        R, t = kabsch(local, W[ok])
        for side in SIDE:
            for lab in ms.labels("shoulder", side):
                if lab in arrays and body.markers.get(lab, ("",))[0] == "torso":
                    p = np.einsum("nji,nj->ni", R, arrays[lab][ok] - t)
                    seen[side].append(p[np.isfinite(p).all(axis=1)])
    placements, markers, shifts = dict(body.placements), dict(body.markers), {}
    for side, (s, _) in SIDE.items():
        labs = [lab for lab in ms.labels("shoulder", side) if lab in markers]
        pts = np.concatenate(seen[side]) if seen[side] else np.empty((0, 3))
        if len(labs) != 1 or len(pts) < MIN_WALKING_FRAMES or f"shoulder_{s}" not in placements:
            continue
        d = np.median(pts, axis=0) - markers[labs[0]][1]
        placements[f"shoulder_{s}"] = placements[f"shoulder_{s}"] + d
        markers[labs[0]] = ("torso", markers[labs[0]][1] + d)
        shifts[side] = d
    return replace(body, placements=placements, markers=markers), shifts


CENTROID_ROLES = ("wrist",)


def _centroid_markers(ms: MarkerSet, offsets: dict) -> dict:
    """Virtual markers at the centroid of a wrist's marker pair (label ``A+B``): the wrist
    centre, which a forearm turning about its long axis (a pronation the paper's arm cannot
    make) does not move. Inverse kinematics tracks these in place of the pair."""
    out = {}
    for role in CENTROID_ROLES:
        for _, side in ms.role_keys(role):
            labs = ms.labels(role, side)
            if len(labs) >= 2 and all(lab in offsets for lab in labs):
                segs = {offsets[lab][0] for lab in labs}
                if len(segs) == 1:
                    out["+".join(labs)] = (segs.pop(), np.mean([offsets[lab][1] for lab in labs], axis=0))
    return out


def _distal_centre(r: _Roles, joint: str, side: str, proximal, medial_hint, info: SubjectInfo, mm: float,
                   wand_role: str | None, wand=None, assumed: dict | None = None, warn: list | None = None):
    """Knee, ankle or elbow centre: midpoint of lateral and medial markers, else the chord."""
    lat, med = r.get(f"{joint}_lat", side), r.get(f"{joint}_med", side)
    if lat is None:
        if joint == "elbow":
            return None
        raise CalibrationError(f"no lateral {joint} marker ({', '.join(r.ms.labels(joint + '_lat', side))})")
    if med is not None:
        return lm.midpoint(lat, med)
    w = info.widths_m.get((joint, side))
    if not w and assumed and joint in assumed:
        w = assumed[joint]
        if warn is not None:
            warn.append(f"{side} {joint} width assumed {w} m (not measured)")
    if wand is None and wand_role:
        # a knee alignment device, where the static has one, sets the plane of both chords (Plug-in
        # Gait's KAD: the knee axis, and the ankle's with no tibial torsion)
        wand = r.get("knee_wand", side) if joint in ("knee", "ankle") else None
        wand = wand if wand is not None else r.get(wand_role, side)
    if not w or (wand is None and joint != "elbow"):
        raise CalibrationError(f"the {side} {joint} centre needs a medial marker, or a {joint} width "
                               f"(PROCESSING:{side[0].upper()}{joint.capitalize()}Width) and a wand marker")
    if joint == "elbow":
        return lm.elbow_centre(lat, proximal, wand, w / 2 + mm, 1.0 if side == "right" else -1.0, medial_hint)
    return lm.chord(proximal, lat, wand, w / 2 + mm, medial_hint)


def _endpoints(name: str, seg: dict, c: dict) -> tuple[str, str]:
    s = f"_{name[-1]}" if seg.get("side") else ""
    return {"pelvis": ("midh", "omphalion"), "torso": ("omphalion", "neck"), "head": ("neck", "vertex"),
            "thigh": (f"hip{s}", f"knee{s}"), "shank": (f"knee{s}", f"ankle{s}"), "foot": (f"heel{s}", f"toe{s}"),
            "upper_arm": (f"shoulder{s}", f"elbow{s}"), "forearm": (f"elbow{s}", f"wrist{s}"),
            "hand": (f"wrist{s}", f"hand_end{s}")}[seg["base"]]


def _mean_rotation(R: np.ndarray) -> np.ndarray:
    """Chordal mean of rotations (n, 3, 3), NaN frames ignored (Hartley et al. 2013)."""
    ok = np.isfinite(R).all(axis=(1, 2))
    U, _, Vt = np.linalg.svd(R[ok].mean(axis=0))
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def _frame_rotations(definition: Definition, frames: dict) -> dict:
    """For each child of a joint with fewer than 3 DOF, E = the part of the static anatomical
    child-in-parent rotation its DOFs cannot make, taken after them: R_rel = R_dof E (an
    intrinsic Euler decomposition, the joint's axes first, then the missing ones, ab/adduction
    (x) before axial rotation (y) so that a large static pronation sits in the last angle, away
    from the sequence's singularity), averaged over the static. The joint then turns about the parent's anatomical axes and the child's
    anatomical frame rides on it, rotated by E (tibial torsion, forearm pronation, toe-out)."""
    from scipy.spatial.transform import Rotation
    out = {}
    for j in definition.joints.values():
        if len(j.dofs) >= 3 or j.parent not in frames or j.child not in frames:
            continue
        rel = np.einsum("nji,njk->nik", frames[j.parent][1], frames[j.child][1])
        ok = np.isfinite(rel).all(axis=(1, 2))
        if not ok.any():
            continue
        axes = ["XYZ"[int(np.argmax(np.abs(d.axis)))] for d in j.dofs]
        seq = "".join(axes + [a for a in "XYZ" if a not in axes])
        ang = Rotation.from_matrix(rel[ok]).as_euler(seq)
        E = Rotation.from_euler(seq[len(axes):], ang[:, len(axes):]).as_matrix()
        out[j.child] = _mean_rotation(E)
    return out


def _placements(definition: Definition, frames: dict, c: dict, lengths: dict, height: float,
                trunk_base: np.ndarray) -> dict:
    """Each joint centre in its parent's frame (median over the static); a joint whose centre
    the markers cannot give goes the parent's length down (or up) its long axis, the shoulders
    at Winter's bi-acromial width (0.259 H), up the trunk from ``trunk_base``."""
    out = {}
    for j in definition.joints.values():
        if j.name in c and j.parent in frames:
            o, R = frames[j.parent]
            out[j.name] = _median(lm.to_local(o, R, c[j.name]))
        elif j.name == "lumbar":
            out[j.name] = np.array([0.0, lengths["pelvis"], 0.0])
        elif j.name == "neck":
            out[j.name] = np.array([0.0, lengths["torso"], 0.0])
        elif j.name.startswith("shoulder"):
            side = 1.0 if j.name.endswith("_r") else -1.0
            out[j.name] = trunk_base + np.array([0.0, 0.9 * lengths["torso"], side * 0.1295 * height])
        else:
            out[j.name] = np.array([0.0, -lengths[j.parent], 0.0])
    return out


TRUNK_COM_BOUND = 0.3              # the trunk's centre of mass moves by at most this fraction of its length


def standing_trunk_com(body: Body, model, Q: np.ndarray, cop: np.ndarray) -> tuple[Body, np.ndarray, bool]:
    """Move the trunk's centre of mass so that the body's stands over the mean centre of pressure.

    Standing still in the configurations ``Q``, the whole body's centre of mass is to lie over
    the plates' mean centre of pressure ``cop``. Standing still the mean of the inertial terms
    vanishes, so the mean CoP is the centre of mass's ground projection (Winter 2009,
    sec. 7.3). De Leva (1996) places each segment's centre of mass along its long axis only; the
    trunk's, the largest mass, sits in front of or behind that line by centimetres, which the
    static's plates measure. Only the trunk moves: the limbs' centres lie close to their long
    bones. The move is clamped to ``TRUNK_COM_BOUND`` of the trunk's length.

    Parameters
    ----------
    body : human.Body
        The calibrated body.
    model : pinocchio.Model
        The body's model (``human.build_model(body)``), with a ``torso`` frame.
    Q : (n, nq) ndarray
        Configurations over the standing frames: base position (m) and unit quaternion
        (x, y, z, w), joints (rad).
    cop : (n, 2) ndarray
        The plates' combined centre of pressure in the lab, m, per frame of ``Q`` (NaN rows
        skipped).

    Returns
    -------
    body : human.Body
        The body with its trunk's centre of mass moved.
    shift : (2,) ndarray
        The whole body's horizontal centre-of-mass shift, lab frame, m.
    clamped : bool
        Whether the move was clamped to ``TRUNK_COM_BOUND`` of the trunk's length.

    References
    ----------
    .. [1] Winter 2009, sec. 7.3.
    .. [2] de Leva 1996.
    """
    from dataclasses import replace

    import pinocchio as pin
    ok = np.isfinite(cop).all(axis=1)
    data = model.createData()
    j = model.frames[model.getFrameId("torso")].parentJoint
    com, rot = [], []
    for q in Q[ok]:
        com.append(pin.centerOfMass(model, data, q)[:2])
        rot.append(data.oMi[j].rotation.copy())
    d = cop[ok].mean(axis=0) - np.mean(com, axis=0)
    seg = body.segments["torso"]
    R = np.mean(rot, axis=0)
    move = R.T @ np.array([d[0], d[1], 0.0]) * body.mass_kg / seg.mass_kg     # in the joint frame
    limit = TRUNK_COM_BOUND * seg.length_m
    clamped = bool(np.linalg.norm(move) > limit)
    if clamped:
        move *= limit / np.linalg.norm(move)
    E = body.frame_rotations.get("torso", np.eye(3))
    segments = dict(body.segments)
    segments["torso"] = replace(seg, com_m=seg.com_m + E.T @ move)
    return replace(body, segments=segments), (R @ move)[:2] * seg.mass_kg / body.mass_kg, clamped
