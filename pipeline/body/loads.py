"""Carried loads: a rigid mass added to the digital human at a named site.

Sites (segment, point in its ISB frame as a fraction of the segment length):
``hand_left``/``hand_right`` - at the grip, halfway down the hand; ``back`` - a backpack, 15 cm
behind the torso's long axis at half its height (from de Leva's omphalion, where the axis starts:
the lumbar joint, the torso frame's origin, may sit behind it). ``hands`` splits the mass between
both hands.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from pipeline.body import ranges

SITES = {"hand_left": [("hand_l", (0.0, -0.5, 0.0))], "hand_right": [("hand_r", (0.0, -0.5, 0.0))],
         "hands": [("hand_l", (0.0, -0.5, 0.0)), ("hand_r", (0.0, -0.5, 0.0))],
         "back": [("torso", (-0.15, 0.5, 0.0))]}


class LoadError(ValueError):
    pass


@dataclass(frozen=True)
class Load:
    site: str
    mass_kg: float

    @property
    def name(self) -> str:
        return f"load_{self.site}_{self.mass_kg:g}kg"


def parse(text: str) -> Load:
    """``hand_right=10kg`` (or ``back=8``) -> Load."""
    m = re.fullmatch(r"\s*([a-z_]+)\s*=\s*([0-9]*\.?[0-9]+)\s*(kg)?\s*", text or "")
    if not m or m.group(1) not in SITES:
        raise LoadError(f"--load {text!r}: give SITE=MASSkg with SITE one of {', '.join(SITES)} (e.g. hand_right=10kg)")
    mass = float(m.group(2))
    if why := ranges.problem("load_kg", mass):
        raise LoadError(f"--load {text!r}: {why}")
    return Load(m.group(1), mass)


def points(model, body_lengths: dict, load: Load) -> list[tuple[int, np.ndarray, float]]:
    """Place each part of a load on the body.

    Each point is placed in its segment's ISB frame (``SITES``); the torso's from de Leva's
    omphalion, the bottom of its long axis, which the torso frame's origin, the lumbar joint,
    may sit behind (pipeline/core/calibration.py).

    Parameters
    ----------
    model : pinocchio.Model
        The digital human (``human.build_model`` or its URDF).
    body_lengths : dict
        Segment -> length, m.
    load : Load
        The load and its site.

    Returns
    -------
    list of (int, (3,) ndarray, float)
        Per part: the joint carrying it, the point in that joint's frame (m) and its mass (kg).

    Raises
    ------
    LoadError
        A back load on a model without the digital human's neck joint.
    """
    parts = SITES[load.site]
    out = []
    for seg, frac in parts:
        fid = model.getFrameId(seg)
        fr = model.frames[fid]
        if seg == "torso":
            # the axis runs from the omphalion to the neck: the neck's place, its length down
            if not model.existJointName("neck_flexion"):
                raise LoadError(f"{model.name} has no neck joint: a back load needs the digital human's torso")
            neck = fr.placement.actInv(model.jointPlacements[model.getJointId("neck_flexion")].translation)
            base = neck - [0.0, body_lengths[seg], 0.0]
            local = base + [frac[0], frac[1] * body_lengths[seg], 0.0]
        else:
            local = np.array(frac) * body_lengths[seg]
        out.append((fr.parentJoint, fr.placement.act(local), load.mass_kg / len(parts)))
    return out


def with_load(model, parts):
    """A copy of ``model`` with each part's point mass added to its joint's body, and a frame
    ``load_<k>`` at each point."""
    import pinocchio as pin
    m = model.copy()
    for k, (j, p, mass) in enumerate(parts):
        m.inertias[j] = m.inertias[j] + pin.Inertia(mass, p, np.zeros((3, 3)))
        m.addFrame(pin.Frame(f"load_{k}", j, pin.SE3(np.eye(3), p), pin.FrameType.OP_FRAME))
    return m
