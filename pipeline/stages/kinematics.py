"""The kinematics stage."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from pipeline.body import human, markersets
from pipeline.core.joint_angles import (
    KinematicsOptions,
    aliases_of,
    capture_tables,
    solve_capture,
    untracked_labels,
    walk_labels,
)
from pipeline.stages.runner import Stage

KINEMATICS_VERSION = "12"


TABLES = ("joint_angles", "pelvis_pose", "marker_residuals", "kinematics_quality", "validation")
STAGE = Stage("kinematics", KINEMATICS_VERSION, reads=("markers", "model_outputs"), writes=(*TABLES, "stage_failures"))


def marker_inputs(sub: dict, markers) -> dict:
    """``solve_capture``'s (and ``ik_problem``'s) ``untracked`` and ``rename`` for a capture's
    ``markers`` rows of subject ``sub`` (its ``subjects`` row): its marker set's untracked labels,
    and the capture's labels in that set."""
    ms = markersets.load(sub["marker_set"])[sub["marker_set"]]
    return {"untracked": untracked_labels(ms), "rename": walk_labels(markers, ms, aliases_of(sub))}


def run(derived: Path, opts: KinematicsOptions = KinematicsOptions(), force: bool = False) -> dict:
    from pipeline.stages import runner

    def work(row, sub, t):
        model = human.load_urdf(Path(derived).resolve() / sub["model_path"])
        sol = solve_capture(model, t["markers"], row["point_rate_hz"], opts, **marker_inputs(sub, t["markers"]))
        tables = capture_tables(model, row["capture_id"], row["point_rate_hz"], sol, t["model_outputs"], opts)
        return [(name, row["capture_id"], tables[name]) for name in TABLES]

    return runner.run(derived, STAGE.name, KINEMATICS_VERSION, asdict(opts), ("markers",), STAGE.reads, work, force)
