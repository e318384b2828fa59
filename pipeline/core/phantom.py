"""A phantom with known answers: a digital human of chosen stature, mass and sex, moved along
known joint trajectories, written as a real C3D file (markers + force plates).

The markers follow any marker set of ``schema/markersets/`` (default ``lyon_isb``), placed so
that the fit's own rules for that set recover the body exactly: the pelvis markers obey the
set's hip regression (Davis 1991 or Harrington 2007) read backwards around the true hip
centres; knee/ankle/elbow pairs straddle the true centres, or a lateral marker sits at half
the written width plus a marker radius on the joint axis with its wand in the frontal plane
(Plug-in Gait's chord); the acromion sits 17 % of the bi-acromial width above the shoulder
centre (Rab 2002); C7 and the jugular notch straddle the neck; the vertex is at the stature;
the lumbar joint sits where calibration puts it (as deep behind the ASIS as OpenSim's back
joint where the set marks the trunk; everything on the trunk placed from de Leva's omphalion
level). Plug-in Gait's leg lengths and widths are written as PROCESSING parameters
(``file_params``). The plates carry exactly the wrench the motion needs: m (c'' - g) and the
rate of change of the angular momentum about the centre of mass (Pinocchio's centroidal
momentum, differentiated at the point rate), split between the feet in contact so that each
plate's centre of pressure is its foot's plus a common shift that keeps the total moment.
Files are float C3D with explicit analog scales and offsets, written with the ``c3d`` package
and readable by ezc3d (tests read every phantom back with both).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.body import anthropometry, human, markersets
from pipeline.body.landmarks import MARKER_RADIUS_M
from pipeline.core.calibration import LUMBAR_DEPTH, LUMBAR_FRACTION

WIDTH_M = {"knee": 0.10, "ankle": 0.07, "elbow": 0.07, "wrist": 0.05}
PELVIS_DEPTH_M = 0.16
PLATE_WIDTH_M, PLATE_LENGTH_M = 0.30, 6.0


def leg_length_m(height_m: float) -> float:
    """The leg length the phantom writes for Plug-in Gait (PROCESSING:LLegLength).

    Parameters
    ----------
    height_m : float
        The stature, m.

    Returns
    -------
    float
        The leg length, m: 0.53 of the stature.
    """
    return 0.53 * height_m


def file_params(body: human.Body, marker_set: str = "lyon_isb") -> dict:
    """PROCESSING parameters a capture of this phantom carries (Vicon units: mm).

    The stature, and for a Plug-in Gait set (Davis's hip rule) the leg lengths and the knee,
    ankle, elbow and wrist widths its rules need.

    Parameters
    ----------
    body : human.Body
        The phantom's body.
    marker_set : str, default "lyon_isb"
        The marker set the capture wears (schema/markersets/).

    Returns
    -------
    dict of str to float
        Parameter name (``Height``; with a Plug-in Gait set also ``LLegLength``, ``RLegLength``,
        ``LKneeWidth``, ``RKneeWidth``, ...) -> value, mm.
    """
    out = {"Height": body.height_m * 1000.0}
    if markersets.load(marker_set)[marker_set].hip == "davis":
        for S in "LR":
            out[f"{S}LegLength"] = leg_length_m(body.height_m) * 1000.0
            for j, w in WIDTH_M.items():
                out[f"{S}{j.capitalize()}Width"] = w * 1000.0
    return out


def phantom_body(height_m: float = 1.75, mass_kg: float = 75.0, sex: str = "M", subject_id: str = "phantom",
                 marker_set: str = "lyon_isb") -> human.Body:
    """A body of Winter's stature fractions wearing the markers of a marker set.

    Each marker is placed so that the fit's rules for that set recover the body exactly (module
    docstring): the pelvis markers obey the set's hip regression (Davis 1991 or Harrington 2007)
    read backwards around the true hip centres; knee, ankle and elbow markers straddle the true
    centres or sit on the joint axis at half the written width plus a marker radius; the
    acromion sits 17 % of the bi-acromial width above the shoulder centre (Rab 2002); the vertex
    is at the stature. Technical clusters sit at fixed, arbitrary spots on their segments.

    Parameters
    ----------
    height_m : float, default 1.75
        Stature, m.
    mass_kg : float, default 75.0
        Body mass, kg.
    sex : str, default "M"
        ``"M"`` or ``"F"`` (the segment inertias' table).
    subject_id : str, default "phantom"
        The body's subject id.
    marker_set : str, default "lyon_isb"
        The marker set worn (schema/markersets/).

    Returns
    -------
    human.Body
        The body: segments, joint placements, markers and soles, in SI units.

    References
    ----------
    .. [1] Davis (1991): the hip regression of Plug-in Gait sets.
    .. [2] Harrington et al. (2007): the hip regression of marker-only sets.
    .. [3] Rab (2002): the shoulder centre 17 % of the bi-acromial width below the acromion.
    """
    ms = markersets.load(marker_set)[marker_set]
    d = human.load_definition()
    H = height_m
    mm = MARKER_RADIUS_M
    L = {n: s["stature_fraction"] * H for n, s in d.segments.items()}
    L["pelvis"] = LUMBAR_FRACTION / (1 - LUMBAR_FRACTION) * L["torso"]
    ankle_h = 0.039 * H
    # the vertex at the stature when standing
    L["head"] = H - (ankle_h + L["shank_l"] + L["thigh_l"] + L["pelvis"] + L["torso"])
    hw = 0.09 * H / 1.75                                    # half the hip-centre distance
    if ms.hip == "davis":       # Davis (1991) read backwards: where the ASIS sit around those hips
        C = 0.115 * leg_length_m(H) * 1000 - 15.3
        atd = 0.1288 * leg_length_m(H) * 1000 - 48.56
        aa = (hw * 1000 + C * np.sin(0.5)) / 1000
        hx = (C * np.cos(0.5) * np.sin(0.314) - (atd + mm * 1000) * np.cos(0.314)) / 1000
        hy = (-C * np.cos(0.5) * np.cos(0.314) - (atd + mm * 1000) * np.sin(0.314)) / 1000
    else:                       # Harrington (2007) read backwards
        aa = (hw * 1000 - 7.3) / 0.33 / 2000
        hx, hy = (-0.24 * PELVIS_DEPTH_M * 1000 - 9.9) / 1000, (-0.30 * 2 * aa * 1000 - 10.9) / 1000
    lumbar = _lumbar(ms, -hx, 2 * aa, L["pelvis"])
    base = [0, L["pelvis"], 0] - lumbar     # the trunk's points, from the omphalion, in its joint's frame
    placements = {"hip_l": np.array([0, 0, -hw]), "hip_r": np.array([0, 0, hw]),
                  "lumbar": lumbar, "neck": base + [0, L["torso"], 0]}
    sho = 0.1295 * H - 0.03
    for side, sign in (("l", -1.0), ("r", 1.0)):
        # acromions level with the neck (the neck rule of sets without C7 is their midpoint)
        placements[f"shoulder_{side}"] = base + [0, L["torso"] - 0.17 * 2 * sho, sign * sho]
        for j, parent in (("knee", "thigh"), ("ankle", "shank"), ("elbow", "upper_arm"), ("wrist", "forearm")):
            placements[f"{j}_{side}"] = np.array([0, -L[f"{parent}_{side}"], 0])
    # Plug-in Gait's wrist bar is dorsal: its midpoint M sits where the centre is d from M, square
    # to the line from the elbow to M (on the circle over elbow-wrist, Thales)
    d_w, L_f = WIDTH_M["wrist"] / 2 + mm, L["forearm_l"]
    wrist_bar = ([-np.sqrt((L_f - d_w ** 2 / L_f) * d_w ** 2 / L_f), -L_f + d_w ** 2 / L_f, 0.0]
                 if "wrist_med" in ms.roles else [0.0, -L_f, 0.0])
    anatomy = {   # role -> (segment, point, spread axis of a centroid role's markers)
        "asis": ("pelvis", lambda s: [-hx, -hy, s * aa]),
        "psis": ("pelvis", lambda s: [-hx - PELVIS_DEPTH_M, -hy, s * 0.045]),
        "sacrum": ("pelvis", lambda s: [-hx - PELVIS_DEPTH_M, -hy, 0.0]),
        "thigh": ("thigh", lambda s: [0, -0.5 * L["thigh_l"], s * 0.08]),
        "knee_lat": ("thigh", lambda s: [0, -L["thigh_l"], s * (WIDTH_M["knee"] / 2 + mm)]),
        "knee_med": ("thigh", lambda s: [0, -L["thigh_l"], -s * (WIDTH_M["knee"] / 2 + mm)]),
        "tibia": ("shank", lambda s: [0, -0.5 * L["shank_l"], s * 0.06]),
        "ankle_lat": ("shank", lambda s: [0, -L["shank_l"], s * (WIDTH_M["ankle"] / 2 + mm)]),
        "ankle_med": ("shank", lambda s: [0, -L["shank_l"], -s * (WIDTH_M["ankle"] / 2 + mm)]),
        "heel": ("foot", lambda s: [-0.05 * H / 1.75, -ankle_h + mm, 0]),     # feet scale with stature
        "toe": ("foot", lambda s: [0.15 * H / 1.75, -ankle_h + mm, 0]),
        "c7": ("torso", lambda s: base + [-0.06, L["torso"], 0]),
        "clav": ("torso", lambda s: base + [0.06, L["torso"], 0]),
        "t10": ("torso", lambda s: base + [-0.11, 0.5 * L["torso"], 0]),
        "strn": ("torso", lambda s: base + [0.11, 0.55 * L["torso"], 0]),
        # Rab (2002): the centre 17 % of the bi-acromial width below the acromion
        "shoulder": ("torso", lambda s: base + (placements["shoulder_r"] - base) * [0, 1, s] + [0, 0.17 * 2 * sho, 0]),
        "gh": ("torso", lambda s: base + (placements["shoulder_r"] - base) * [0, 1, s]),
        "elbow_lat": ("upper_arm", lambda s: [0, -L["upper_arm_l"], s * (WIDTH_M["elbow"] / 2 + mm)]),
        "elbow_med": ("upper_arm", lambda s: [0, -L["upper_arm_l"], -s * (WIDTH_M["elbow"] / 2 + mm)]),
        "wrist": ("forearm", lambda s: wrist_bar),
        "hand_end": ("hand", lambda s: [0, -L["hand_l"], 0]),
        "head": ("head", lambda s: [0, L["head"] - 0.09, 0]),
        "head_top": ("head", lambda s: [0, L["head"], 0]),
    }
    spread = {"toe": [0, 0, 0.03], "wrist": [0, 0, 0.025], "hand_end": [0, 0, 0.022], "head": [0.08, 0, 0.07]}
    markers: dict[str, tuple[str, np.ndarray]] = {}
    for role, (seg, where) in anatomy.items():
        if role not in ms.roles:
            continue
        for _, side in ms.role_keys(role):
            sign = {"left": -1.0, "right": 1.0, None: 1.0}[side]
            name = seg + (f"_{side[0]}" if side and seg + "_l" in d.segments else "")
            centre = np.asarray(where(sign), float)
            labels = ms.labels(role, side)
            for k, lab in enumerate(labels):
                if lab in markers:
                    continue
                off = np.zeros(3)
                if len(labels) == 2:
                    lateral = role == "wrist" and lab in ms.labels("wrist_lat", side)
                    first = k == 0 if role != "wrist" else lateral
                    off = np.asarray(spread[role]) * ((1 if first else -1) * sign)
                elif len(labels) == 4:      # LFHD, RFHD, LBHD, RBHD
                    off = np.asarray(spread[role]) * [1 if k < 2 else -1, 0, -1 if k % 2 == 0 else 1]
                markers[lab] = (name, centre + off)
    rng = np.random.default_rng(11)    # technical clusters: fixed, arbitrary spots on their segment
    for seg, pats in ms.clusters.items():
        for pat in pats:
            for side in (("left", "right") if "{S}" in pat else (None,)):
                lab = pat.replace("{S}", ms.side[side]) if side else pat
                sign = -1.0 if side == "left" else 1.0
                name = seg + (f"_{side[0]}" if side and seg + "_l" in d.segments else "")
                length = L[name]
                markers[lab] = (name, np.array([rng.uniform(-0.05, 0.05), -rng.uniform(0.2, 0.8) * length,
                                                sign * rng.uniform(0.04, 0.08)]))
    heel_toe = {}
    for side, sign in (("l", -1.0), ("r", 1.0)):
        heel, toe = (np.asarray(anatomy[r][1](sign), float) for r in ("heel", "toe"))
        L[f"foot_{side}"] = float(np.linalg.norm(toe - heel))
        heel_toe[f"foot_{side}"] = (heel, toe)
    inertial = human.segment_inertias(mass_kg, L, sex, d, anthropometry.read_de_leva(), heel_toe)
    inertial["torso"] = (inertial["torso"][0], inertial["torso"][1] + base, inertial["torso"][2])
    segments = {n: human.Segment(n, L[n], *inertial[n], "markers") for n in d.segments}
    sole = {f: {"heel": np.array([h[0], -ankle_h, 0.0]), "toe": np.array([t[0] + 0.05 * H / 1.75, -ankle_h, 0.0])}
            for f, (h, t) in heel_toe.items()}
    return human.Body(subject_id, sex, mass_kg, height_m, segments, placements, markers=markers, sole=sole)


def _lumbar(ms, mid_asis_x: float, inter_asis_m: float, pelvis_m: float) -> np.ndarray:
    # where calibration puts it: at de Leva's omphalion level, straight above the hip centres
    # or, where the set marks the trunk, as deep behind the mid-ASIS as OpenSim's back joint
    if ("c7" in ms.roles and "clav" in ms.roles) or "shoulder" in ms.roles:
        return np.array([mid_asis_x - LUMBAR_DEPTH * inter_asis_m, pelvis_m, 0.0])
    return np.array([0.0, pelvis_m, 0.0])


def standing(model, body: human.Body, n_frames: int) -> np.ndarray:
    """Configurations of quiet standing in the anatomical position, soles on z = 0.

    Parameters
    ----------
    model : pinocchio.Model
        The body's model (human.build_model).
    body : human.Body
        The body (its leg lengths and soles place the pelvis).
    n_frames : int
        Number of frames n.

    Returns
    -------
    (n, nq) ndarray
        The same configuration every frame: the base at (0.5, 0, hip height) m, all joint angles zero.
    """
    import pinocchio as pin
    q = pin.neutral(model)
    q[3:7] = pin.Quaternion(human.R_STAND).coeffs()
    hip_height = body.segments["thigh_l"].length_m + body.segments["shank_l"].length_m - body.sole["foot_l"]["heel"][1]
    q[:3] = [0.5, 0.0, hip_height]
    return np.tile(q, (n_frames, 1))


def walking(model, body: human.Body, n_frames: int, rate_hz: float, speed_m_s: float = 1.2,
            period_s: float = 1.1) -> np.ndarray:
    """A smooth synthetic walk: sinusoidal hips, knees, ankles and arm swing in antiphase.

    The pelvis moves at ``speed_m_s`` and is lowered so that the lower foot touches the floor
    (its height smoothed over 50 ms, so the lower sole touches within a few millimetres); the
    trunk and head sway too. Not a physiological gait; a known, smooth one.

    Parameters
    ----------
    model : pinocchio.Model
        The body's model (human.build_model).
    body : human.Body
        The body.
    n_frames : int
        Number of frames n.
    rate_hz : float
        Frame rate, Hz.
    speed_m_s : float, default 1.2
        Forward speed of the pelvis, m/s.
    period_s : float, default 1.1
        Gait cycle period, s.

    Returns
    -------
    (n, nq) ndarray
        Configurations: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    """
    import pinocchio as pin
    t = np.arange(n_frames) / rate_hz
    w = 2 * np.pi / period_s
    Q = standing(model, body, n_frames)
    idx = lambda name: model.joints[model.getJointId(name)].idx_q  # noqa: E731
    for side, phase in (("l", np.pi), ("r", 0.0)):
        ph = w * t + phase
        Q[:, idx(f"hip_{side}_flexion")] = 0.1 + 0.4 * np.sin(ph)
        Q[:, idx(f"knee_{side}_flexion")] = 0.35 + 0.35 * np.sin(ph + 1.2)
        Q[:, idx(f"ankle_{side}_dorsiflexion")] = 0.1 * np.sin(ph - 0.5)
        Q[:, idx(f"shoulder_{side}_flexion")] = -0.3 * np.sin(ph)
        Q[:, idx(f"elbow_{side}_flexion")] = 0.3 + 0.1 * np.sin(ph)
    # the trunk and head sway too, so that every segment's mass shows in the ground reaction
    Q[:, idx("lumbar_flexion")] = 0.05 + 0.05 * np.sin(2 * w * t)
    Q[:, idx("lumbar_lateral_bending")] = 0.04 * np.sin(w * t)
    Q[:, idx("lumbar_axial_rotation")] = 0.06 * np.sin(w * t + 0.5)
    Q[:, idx("neck_flexion")] = 0.08 * np.sin(2 * w * t + 1.0)
    Q[:, idx("neck_axial_rotation")] = 0.1 * np.sin(w * t)
    Q[:, 0] = 0.5 + speed_m_s * t
    from scipy.ndimage import gaussian_filter1d
    data = model.createData()
    soles = [model.getFrameId(f"foot_{s}_{p}") for s in "lr" for p in ("heel", "toe")]
    low = np.zeros(n_frames)
    for i in range(n_frames):
        pin.framesForwardKinematics(model, data, Q[i])
        low[i] = min(data.oMf[f].translation[2] for f in soles)
    # smoothed (50 ms) so that the accelerations, hence the plate forces, are smooth too; the
    # lower sole then touches the floor within a few millimetres
    Q[:, 2] -= gaussian_filter1d(low, sigma=0.05 * rate_hz, mode="nearest")
    return Q


def ground_wrench(model, Q: np.ndarray, rate_hz: float) -> dict:
    """The ground wrench the motion needs.

    :func:`pipeline.core.zmp.required_wrench` on velocities and accelerations by central
    differences at the frame rate.

    Parameters
    ----------
    model : pinocchio.Model
        The body's model.
    Q : (n, nq) ndarray
        Configurations: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    rate_hz : float
        Frame rate, Hz.

    Returns
    -------
    dict of str to ndarray
        ``force`` (n, 3) N; ``cop``, the centre of pressure on z = 0, (n, 3) m; ``free_moment``
        about the vertical at the centre of pressure, (n,) N m.
    """
    from pipeline.core import zmp
    V, A = zmp.velocities(model, Q, 1.0 / rate_hz)
    force, torque, _ = zmp.required_wrench(model, Q, V, A)
    xy = zmp.zmp_of_wrench(force, torque, 0.0)
    cop = np.column_stack([xy, np.zeros(len(Q))])
    free = torque[:, 2] - (cop[:, 0] * force[:, 1] - cop[:, 1] * force[:, 0])
    return {"force": force, "cop": cop, "free_moment": free}


def foot_split(model, Q: np.ndarray, contact_m: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Share of the load per foot from how close each sole is to the floor, and each foot's sole centre.

    A foot's share is in proportion to how far its lowest sole point is below ``contact_m``; where
    neither is, the feet share equally.

    Parameters
    ----------
    model : pinocchio.Model
        The body's model (with ``foot_<side>_heel`` and ``foot_<side>_toe`` frames).
    Q : (n, nq) ndarray
        Configurations: base position (m), base quaternion (x, y, z, w), joint angles (rad).
    contact_m : float, default 0.02
        Height over the floor above which a sole carries no load, m.

    Returns
    -------
    share : (n, 2) ndarray
        Share of the load of the left and right foot, summing to 1 (dimensionless).
    centre : (n, 2, 3) ndarray
        Midpoint of each foot's heel and toe points (left, right), lab frame, m.
    """
    import pinocchio as pin
    data = model.createData()
    n = len(Q)
    height, centre = np.zeros((n, 2)), np.zeros((n, 2, 3))
    for i in range(n):
        pin.framesForwardKinematics(model, data, Q[i])
        for k, s in enumerate("lr"):
            pts = np.array([data.oMf[model.getFrameId(f"foot_{s}_{p}")].translation for p in ("heel", "toe")])
            height[i, k], centre[i, k] = pts[:, 2].min(), pts.mean(axis=0)
    w = np.clip(contact_m - height, 0.0, None)
    w[w.sum(axis=1) == 0] = 0.5
    return w / w.sum(axis=1, keepdims=True), centre


def _plate_corners(side: int) -> np.ndarray:
    """Plate 1 under the left foot path (lab y > 0), plate 2 under the right; z of the plate
    frame points down (x = c1->c0, y = c3->c0), as most plates are installed."""
    x0, x1 = 0.0, PLATE_LENGTH_M
    y0, y1 = (0.0, PLATE_WIDTH_M) if side == 0 else (-PLATE_WIDTH_M, 0.0)
    return np.array([[x1, y0, 0.0], [x0, y0, 0.0], [x0, y1, 0.0], [x1, y1, 0.0]])


def write_c3d(path: str | Path, body: human.Body, Q: np.ndarray, rate_hz: float = 100.0,  # noqa: PLR0915 - the phantom's capture, file section by section
              analog_per_frame: int = 10, noise_m: float = 0.0, gap_fraction: float = 0.0,
              seed: int = 0, params: dict | None = None) -> dict:
    """Write the phantom capture; returns the truth (markers m, wrench per plate, the feet's shares).

    A float C3D file: the markers (mm) and two force plates' analog channels (N, N mm), plate 1
    under the left foot's path and plate 2 under the right's, each carrying its foot's share of
    the ground wrench the motion needs.

    Parameters
    ----------
    path : str or pathlib.Path
        The C3D file written.
    body : human.Body
        The phantom's body.
    Q : (n, nq) ndarray
        Configurations of the body's model (human.build_model): base position (m), base
        quaternion (x, y, z, w), joint angles (rad).
    rate_hz : float, default 100.0
        Point (frame) rate, Hz.
    analog_per_frame : int, default 10
        Analog samples per frame.
    noise_m : float, default 0.0
        Standard deviation of the Gaussian noise added to the written marker positions, m.
    gap_fraction : float, default 0.0
        Fraction of marker samples written as missing, at random.
    seed : int, default 0
        Seed of the noise and the gaps.
    params : dict of str to float, optional
        PROCESSING parameters written (e.g. ``file_params``), name -> value.

    Returns
    -------
    dict
        The truth: ``labels`` (list of str), ``markers_m`` (n, M, 3) noise-free marker positions
        m, ``valid`` (n, M) bool (False: a gap), ``plates`` (per plate, a dict of ``force``
        (n, 3) N, ``cop`` (n, 3) m, ``free_moment`` (n,) N m and ``moment_centre`` (n, 3) N m
        about the plate's centre, lab frame), ``wrench`` (``ground_wrench``) and ``share``
        (n, 2) (``foot_split``).
    """
    import c3d
    import pinocchio as pin

    from pipeline.io import forceplate
    model = human.build_model(body)
    data = model.createData()
    labels = sorted(body.markers)
    n = len(Q)
    pts = np.zeros((n, len(labels), 3))
    fids = [model.getFrameId(f"marker_{lab}") for lab in labels]
    for i in range(n):
        pin.framesForwardKinematics(model, data, Q[i])
        pts[i] = [data.oMf[f].translation for f in fids]
    rng = np.random.default_rng(seed)
    measured = pts + rng.normal(0.0, noise_m, pts.shape) if noise_m else pts.copy()
    valid = rng.random(pts.shape[:2]) >= gap_fraction
    wrench = ground_wrench(model, Q, rate_hz)
    share, centre = foot_split(model, Q)
    shift = wrench["cop"] - np.einsum("nk,nki->ni", share, centre)
    shift[:, 2] = 0.0
    channels, truth_plates = [], []
    for k in range(2):
        F = share[:, k, None] * wrench["force"]
        cop = centre[:, k] + shift
        cop[:, 2] = 0.0
        tz = share[:, k] * wrench["free_moment"]
        R, c = forceplate.plate_frame(_plate_corners(k))
        M = np.cross(cop - c, F) + np.column_stack([np.zeros(n), np.zeros(n), tz])
        f_p, m_p = F @ R, M @ R                       # into the plate frame (R columns = plate axes)
        channels.append(np.column_stack([f_p, m_p * 1000.0]))     # N and N mm
        truth_plates.append({"force": F, "cop": cop, "free_moment": tz, "moment_centre": M})
    analog = np.concatenate(channels, axis=1)       # (n, 12)
    # each frame's value held over the samples centred on it: the analog signal a plate with
    # one frame's bandwidth would give, and what a centred one-frame average reads back exactly
    k = np.minimum(np.floor(np.arange(n * analog_per_frame) / analog_per_frame + 0.5).astype(int), n - 1)
    analog_up = analog[k]

    w = c3d.Writer(point_rate=float(rate_hz), analog_rate=float(rate_hz * analog_per_frame), point_scale=-1.0)
    frames = np.empty((n, 2), dtype=object)   # built by hand: add_frames mis-shapes equal counts
    for i in range(n):
        p = np.zeros((len(labels), 5), dtype=np.float32)
        p[:, :3] = measured[i] * 1000.0
        p[~valid[i], 3] = -1.0
        p[~valid[i], :3] = 0.0
        frames[i, 0] = p
        frames[i, 1] = analog_up[i * analog_per_frame:(i + 1) * analog_per_frame].T.astype(np.float32)
    w.add_frames(frames)
    w.set_point_labels(labels)
    names = [f"{a}{k + 1}" for k in range(2) for a in ("Fx", "Fy", "Fz", "Mx", "My", "Mz")]
    w.set_analog_labels(names)
    w.set_analog_scales(np.ones(len(names)))
    w.set_analog_offsets(np.zeros(len(names), dtype=np.int16))
    w.set_analog_general_scale(1.0)
    w.analog_group.add_str("UNITS", "", "".join(f"{u:<4}" for u in ["N", "N", "N", "Nmm", "Nmm", "Nmm"] * 2), 4,
                           len(names))
    fp = w.add_group(3, "FORCE_PLATFORM", "force plates")
    fp.add("USED", "", 2, "<h", 2)
    fp.add("TYPE", "", 2, "", np.array([2, 2], np.int16).tobytes(), 2)
    corners = np.stack([_plate_corners(k).T * 1000.0 for k in range(2)], axis=-1).astype(np.float32)  # 3 x 4 x 2
    fp.add("CORNERS", "", 4, "", corners.tobytes(order="F"), 3, 4, 2)
    fp.add("ORIGIN", "", 4, "", np.zeros((3, 2), np.float32).tobytes(order="F"), 3, 2)
    fp.add("CHANNEL", "", 2, "", (np.arange(1, 13, dtype=np.int16).reshape(2, 6).T).tobytes(order="F"), 6, 2)
    fp.add("ZERO", "", 2, "", np.array([0, 0], np.int16).tobytes(), 2)
    if params:
        proc = w.add_group(4, "PROCESSING", "subject")
        for k, v in params.items():
            proc.add(k.upper(), "", 4, "<f", float(v))
    with open(path, "wb") as fh:
        w.write(fh)
    return {"labels": labels, "markers_m": pts, "valid": valid, "plates": truth_plates, "wrench": wrench,
            "share": share}

