"""The stabilize stage."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from pipeline.body import human
from pipeline.core.retime import TABLES, StabilizeOptions, analyse
from pipeline.stages.runner import Stage

STABILIZE_VERSION = "13"
STAGE = Stage("stabilize", STABILIZE_VERSION, reads=("joint_angles", "pelvis_pose", "gait_events"),
              writes=(*TABLES, "stage_failures"))


def run(derived: Path, opts: StabilizeOptions = StabilizeOptions(), force: bool = False) -> dict:
    from pipeline.stages import runner

    def work(row, sub, t):
        model = human.load_urdf(Path(derived).resolve() / sub["model_path"])
        out = analyse(model, row["capture_id"], row["point_rate_hz"], t["joint_angles"], t["pelvis_pose"],
                      t["gait_events"], opts, sub["subject_id"])
        return [(name, f"{row['capture_id']}.stabilize", out[name]) for name in TABLES]

    return runner.run(derived, STAGE.name, STABILIZE_VERSION, asdict(opts), STAGE.reads, STAGE.reads, work, force)
