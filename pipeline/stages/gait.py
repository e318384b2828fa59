"""The gait stage."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from pipeline.body import human
from pipeline.core.gait_events import GaitOptions, analyse
from pipeline.stages.runner import Stage

GAIT_VERSION = "6"
STAGE = Stage("gait", GAIT_VERSION, reads=("joint_angles", "pelvis_pose", "force_plates_point", "events", "markers", "plates",
                                         "force_plates"),
              writes=("gait_events", "gait_cycles", "cycle_curves", "stage_failures"))


def run(derived: Path, opts: GaitOptions = GaitOptions(), force: bool = False) -> dict:
    from pipeline.body import markersets
    from pipeline.core import joint_angles
    from pipeline.stages import runner

    def work(row, sub, t):
        model = human.load_urdf(Path(derived).resolve() / sub["model_path"])
        ms = markersets.load(sub["marker_set"])[sub["marker_set"]]
        out = analyse(model, row["capture_id"], row["point_rate_hz"], t["joint_angles"], t["pelvis_pose"],
                      t["force_plates_point"], t["events"], opts, t["markers"], ms, t["plates"], t["force_plates"],
                      joint_angles.aliases_of(sub))
        return [(name, row["capture_id"], df) for name, df in out.items()]

    return runner.run(derived, STAGE.name, GAIT_VERSION, asdict(opts), ("pelvis_pose",), STAGE.reads, work, force)
