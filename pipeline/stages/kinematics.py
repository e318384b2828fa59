"""The kinematics stage."""
from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

from pipeline.body import human, markersets
from pipeline.core.joint_angles import (
    KinematicsError,
    KinematicsOptions,
    aliases_of,
    capture_tables,
    solve_capture,
    untracked_labels,
    walk_labels,
)
from pipeline.stages.runner import Stage

KINEMATICS_VERSION = "19"


TABLES = ("joint_angles", "pelvis_pose", "marker_residuals", "kinematics_quality", "validation")
STAGE = Stage("kinematics", KINEMATICS_VERSION, reads=("markers", "model_outputs"), writes=(*TABLES, "stage_failures"))


def marker_inputs(row: dict, sub: dict, markers) -> dict:
    """``solve_capture``'s (and ``ik_problem``'s) ``untracked``, ``rename`` and ``weights`` for a
    capture (its ``captures`` row and ``markers`` rows) of subject ``sub`` (its ``subjects`` row):
    its marker set's untracked labels and the capture's labels in that set; with an OpenSim IK
    setup's weights (``ik_marker_weights``), those weights, and only the markers with a task are
    fitted (as OpenSim's InverseKinematicsTool fits them, the marker set's untracked labels too)."""
    ms = markersets.load(sub["marker_set"])[sub["marker_set"]]
    rename = walk_labels(markers, ms, aliases_of(sub))
    untracked, weights = set(untracked_labels(ms)), None
    given = row.get("ik_marker_weights")
    if isinstance(given, str) and given:
        given = json.loads(given)
        # the setup's tasks decide, over the marker set's untracked labels too (gait2354 fits its
        # acromia on the torso)
        weights = {rename.get(lab, lab): float(given.get(lab, 0.0)) for lab in markers["marker"].unique()}
        untracked = {lab for lab, w in weights.items() if w <= 0}
        if len(weights) - len(untracked) < 4:
            raise KinematicsError(f"the IK setup {row.get('ik_weights_source')} weighs {len(weights) - len(untracked)} of "
                                  "the capture's markers (its tasks name other labels); at least 4 are needed: "
                                  "give the tasks the capture's labels, or remove the setup")
    return {"untracked": untracked, "rename": rename, "weights": weights}


def run(derived: Path, opts: KinematicsOptions = KinematicsOptions(), force: bool = False) -> dict:
    from pipeline.stages import runner

    def work(row, sub, t):
        model = human.load_urdf(Path(derived).resolve() / sub["model_path"])
        sol = solve_capture(model, t["markers"], row["point_rate_hz"], opts, **marker_inputs(row, sub, t["markers"]))
        tables = capture_tables(model, row["capture_id"], row["point_rate_hz"], sol, t["model_outputs"], opts)
        return [(name, row["capture_id"], tables[name]) for name in TABLES]

    return runner.run(derived, STAGE.name, KINEMATICS_VERSION, asdict(opts), ("markers",), STAGE.reads, work, force)
