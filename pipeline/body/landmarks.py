"""Joint centres and segment frames from skin markers. Pure functions of (frames, 3) arrays in
metres, lab frame; NaN in, NaN out. ISB axes throughout: x anterior, y superior, z right.
"""
from __future__ import annotations

import numpy as np

MARKER_RADIUS_M = 0.007     # Plug-in Gait's default (14 mm markers)


def unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def frame_from_axes(y: np.ndarray, z_hint: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3), columns x, y, z: y exact, z from the hint made orthogonal."""
    y = unit(y)
    x = unit(np.cross(y, z_hint))
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def pelvis_frame(lasi, rasi, posterior) -> tuple[np.ndarray, np.ndarray]:
    """Origin (mid-ASIS) and rotation of the pelvis; ``posterior`` is mid-PSIS or the sacrum.

    z runs from the left to the right ASIS, x toward the ASIS from ``posterior`` made
    orthogonal to z, y = z x x (Wu et al. 2002, pelvis).
    """
    origin = 0.5 * (lasi + rasi)
    z = unit(rasi - lasi)
    x = unit(np.cross(np.cross(z, origin - posterior), z))
    y = np.cross(z, x)
    return origin, np.stack([x, y, z], axis=-1)


def to_lab(origin, R, local) -> np.ndarray:
    """Points given in a frame (local: (3,) or (n, 3)) carried to the lab."""
    return origin + np.einsum("nij,nj->ni", R, np.broadcast_to(local, origin.shape))


def to_local(origin, R, points) -> np.ndarray:
    """Lab points (n, 3) expressed in the frame."""
    return np.einsum("nji,nj->ni", R, points - origin)


def hip_davis(inter_asis_m: float, leg_length_m: float, asis_trochanter_m: float | None = None,
              marker_radius_m: float = MARKER_RADIUS_M) -> tuple[np.ndarray, np.ndarray]:
    """Left and right hip joint centres in the pelvis frame (m), Davis et al. (1991).

    Davis RB, Ounpuu S, Tyburski D, Gage JR (1991) A gait analysis data collection and reduction
    technique. Hum Mov Sci 10:575-587; as implemented by Vicon's Plug-in Gait: C = 0.115 L - 15.3
    mm, theta = 28.4 deg, beta = 18 deg, ASIS-trochanter distance 0.1288 L - 48.56 mm unless
    measured. Plug-in Gait's frame is x anterior, y left, z up; returned here in ISB axes.
    """
    L = leg_length_m * 1000.0
    C = 0.115 * L - 15.3
    theta, beta = 0.5, 0.314
    aa = inter_asis_m * 500.0
    mm = marker_radius_m * 1000.0
    atd = asis_trochanter_m * 1000.0 if asis_trochanter_m else 0.1288 * L - 48.56
    x = C * np.cos(theta) * np.sin(beta) - (atd + mm) * np.cos(beta)
    y_left = -(C * np.sin(theta) - aa)
    z_up = -C * np.cos(theta) * np.cos(beta) - (atd + mm) * np.sin(beta)
    left = np.array([x, z_up, -y_left]) / 1000.0
    right = np.array([x, z_up, y_left]) / 1000.0
    return left, right


def hip_harrington(pelvis_width_m: float, pelvis_depth_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Left and right hip joint centres in the pelvis frame (m), Harrington et al. (2007).

    Harrington ME, Zavatsky AB, Lawson SEM, Yuan Z, Theologis TN (2007) Prediction of the hip
    joint centre in adults, children, and patients with cerebral palsy based on magnetic resonance
    imaging. J Biomech 40:595-602, eq. (1)-(3): x = -0.24 PD - 9.9 mm, y = -0.30 PW - 10.9 mm,
    z = +-(0.33 PW + 7.3) mm; PW inter-ASIS width, PD ASIS-PSIS depth (ISB frame, origin mid-ASIS).
    """
    pw, pd = pelvis_width_m * 1000.0, pelvis_depth_m * 1000.0
    x, y, z = -0.24 * pd - 9.9, -0.30 * pw - 10.9, 0.33 * pw + 7.3
    return np.array([x, y, -z]) / 1000.0, np.array([x, y, z]) / 1000.0


def chord(proximal, lateral, wand, offset_m: float, medial_hint) -> np.ndarray:
    """Joint centre from a lateral marker, the proximal joint centre and a wand marker
    (Plug-in Gait's chord function): the point at ``offset_m`` from ``lateral`` in the plane of
    the three, where the line to ``proximal`` is perpendicular to the line to ``lateral``.

    ``medial_hint`` is any point on the medial side (the other hip, the body's midline); it
    picks which of the two solutions in the plane is the joint centre.
    """
    h = proximal - lateral
    L = np.linalg.norm(h, axis=-1, keepdims=True)
    hu = h / L
    normal = np.cross(h, wand - lateral)
    perp = unit(np.cross(normal, hu))
    side = np.sign(np.einsum("ni,ni->n", perp, medial_hint - lateral))[:, None]
    perp = perp * np.where(side == 0, 1.0, side)
    cos_a = np.clip(offset_m / L, -1.0, 1.0)
    return lateral + offset_m * (cos_a * hu + np.sqrt(1.0 - cos_a ** 2) * perp)


def elbow_centre(lateral, shoulder, wrist, offset_m: float, side_sign: float, medial_hint) -> np.ndarray:
    """Elbow joint centre ``offset_m`` medial of the lateral epicondyle marker, along the flexion
    axis: the normal of the plane of shoulder, elbow and wrist (lateral = side_sign x
    (upper arm x forearm); side_sign +1 right, -1 left). Where the elbow is nearly straight
    (< 20 deg) that plane is undefined and the chord (square to the line to the shoulder, in the
    plane of shoulder, epicondyle and ``medial_hint``, a point on the trunk) is used instead."""
    upper, fore = unit(lateral - shoulder), unit(wrist - lateral)
    n = np.cross(upper, fore)
    bent = (np.linalg.norm(n, axis=-1) > np.sin(np.radians(20)))[:, None]
    along_axis = lateral - offset_m * side_sign * unit(n)
    return np.where(bent, along_axis, chord(shoulder, lateral, medial_hint, offset_m, medial_hint))


def wrist_centre(radial, ulnar, elbow, offset_m: float, side_sign: float) -> np.ndarray:
    """Plug-in Gait's wrist joint centre: the wrist-bar midpoint moved ``offset_m`` (half the
    wrist thickness plus a marker radius) toward the palm, square to the bar and the forearm."""
    mid = midpoint(radial, ulnar)
    return mid + offset_m * side_sign * unit(np.cross(radial - ulnar, mid - elbow))


def midpoint(a, b) -> np.ndarray:
    return 0.5 * (a + b)


def offset_toward(marker, target, distance_m: float) -> np.ndarray:
    """The point ``distance_m`` from ``marker`` toward ``target`` (a joint centre from one
    surface marker and a known width)."""
    return marker + distance_m * unit(target - marker)


def distance(a, b) -> np.ndarray:
    return np.linalg.norm(a - b, axis=-1)
