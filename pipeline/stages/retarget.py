"""The retarget stage."""
from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import store
from pipeline.body import robots
from pipeline.core import biped as bp
from pipeline.core import gait_events, walk_tables
from pipeline.core.retargeting import Mapping, Retargeted, load_mapping, retarget
from pipeline.io import resources, timing
from pipeline.stages import synthesize
from pipeline.stages.runner import Stage

RETARGET_VERSION = "11"


TABLES = ("robot_trajectories", "retarget_quality", "pelvis_pose", "zmp", "stability", "stabilization", "walks")
STAGE = Stage("retarget", RETARGET_VERSION, reads=("walks", "joint_angles", "pelvis_pose", "stability", "zmp"),
              writes=(*TABLES, "stage_failures"))


# ---- the stage ----------------------------------------------------------------------------

@dataclass(frozen=True)
class RetargetOptions:
    robot: str = "h7"                 # a robot in schema/robots/, or a .toml of one
    mapping: str | None = None        # default schema/robots/<robot>_mapping.toml
    variants: tuple = ("stabilized",)  # the human walks' variants to retarget
    method: str = "paper"
    gain_k: float = 0.6
    tolerance_mm: float = 1.0
    max_iterations: int = 20


def robot_variant(robot: str, variant: str) -> str:
    """The robot walk's variant name: the robot's, or <robot>_<human variant>."""
    return robot if variant == "stabilized" else f"{robot}_{variant}"


WALK_TABLES = ("joint_angles", "pelvis_pose", "stability", "zmp")


def walk_files(derived: Path, table: str, row: dict) -> list[Path]:
    """A walk's files of a table: synthesize's, the stabilize stage's (a capture's walks) and,
    for a robot's walk, the retarget's."""
    return [p for name in (row["walk_id"], f"{row['walk_id']}.stabilize", f"{row['walk_id']}.{row['variant']}")
            if (p := store.table_path(derived, table, row["dataset"], name)).exists()]


def walk_sources(derived: Path, row: dict) -> list[Path]:
    """The files a walk's retarget reads (its tables' files), to key the stage's skip."""
    files = [f for t in WALK_TABLES for f in walk_files(derived, t, row)]
    if not files:
        raise ValueError(f"walk {row['walk_id']}: no tables (run gaitware all)")
    return files


def walk_rows(derived: Path, table: str, row: dict, variant: str | None = None) -> pd.DataFrame:
    """A walk's rows of a table, of its own variant or ``variant`` (one of its files' others)."""
    variant = variant or row["variant"]
    for p in walk_files(derived, table, row):
        # filtered in Arrow: a capture's file holds every variant, and making pandas strings of
        # the rows then dropped costs more than reading them
        d = store.read_rows(p, walk_id=row["walk_id"], variant=variant)
        if len(d):
            return d
    raise ValueError(f"walk {row['walk_id']}: no {table} rows of variant {variant!r} (run gaitware all)")


def human_walk(derived: Path, row: dict) -> tuple:
    """(human model, frames, t s, Q, feet down, target ZMP (n, 2)) of a stabilized walk's
    ``walks`` row."""
    wid = row["walk_id"]
    if row["body_kind"] == "capture":
        model = synthesize.capture_source(derived, wid)[0]
    else:
        state = store.read_json(derived / "state" / "synthesize" / f"{wid}.json")
        if not state:
            raise ValueError(f"walk {wid}: no record of how it was synthesized (run gaitware synthesize)")
        model = synthesize.body(derived, synthesize.WalkSpec(**state["key"]["spec"]))[0]
    angles, pose, stab, zmp = (walk_rows(derived, t, row) for t in WALK_TABLES)
    frames, Q = gait_events.configurations_from_tables(model, angles, pose)
    t = pose.sort_values("frame")["time_s"].to_numpy()
    return (model, frames, t, Q, *walk_support(stab, zmp, frames))


def walk_support(stab: pd.DataFrame, zmp: pd.DataFrame, frames: np.ndarray) -> tuple[dict, np.ndarray]:
    """(feet down: side letter -> (n,) bool, target ZMP (n, 2) m) at ``frames`` of a walk's
    ``stability`` and ``zmp`` rows."""
    stab = stab.set_index("frame").reindex(frames)
    down = {"l": stab["left_down"].fillna(False).to_numpy(bool), "r": stab["right_down"].fillna(False).to_numpy(bool)}
    target = zmp[zmp.source == "target"].set_index("frame").reindex(frames)[["x_m", "y_m"]].to_numpy()
    return down, target


def robot_tables(rb: bp.Biped, mapping: Mapping, row: dict, frames: np.ndarray, r: Retargeted, opts: RetargetOptions) -> dict:
    """The robot walk's tables: robot_trajectories, retarget_quality and, as for every stabilized
    walk, pelvis_pose (the base), zmp, stability, stabilization and walks (variant: robot_variant)."""
    rm, wid = rb.model, row["walk_id"]
    rv = robot_variant(rm.name, row["variant"])
    tables = walk_tables.tables(rm, wid, frames, r.t, r.res, r.target, r.polys, r.feet.down, f"{rv}_initial", rv, {
        "body": rm.name, "body_kind": "robot", "body_mass_kg": float(sum(i.mass for i in rm.inertias)),
        "steps": len(r.feet.footprints), "dt_s": float(np.median(np.diff(r.t))), "method": opts.method,
        "gain_k": opts.gain_k if opts.method == "paper" else None, "tolerance_mm": opts.tolerance_mm,
        "foot_slide_mm": r.quality["foot_slide_mm"]}, Q_before=r.Q_initial, angles=False)
    names = [rm.names[j] for j in range(2, rm.njoints)]
    iq = np.array([rm.joints[j].idx_q for j in range(2, rm.njoints)])
    n = len(r.t)
    # the walk before re-stabilization too: the physics replay (pipeline/stages/simulate.py) runs both
    tables["robot_trajectories"] = pd.concat([pd.DataFrame({
        "walk_id": wid, "variant": variant, "robot": rm.name, "frame": np.tile(frames.astype(np.int32), len(names)),
        "time_s": np.tile(r.t, len(names)), "joint": np.repeat(names, n), "angle_rad": Q[:, iq].T.ravel(),
        "velocity_rad_s": np.gradient(Q[:, iq], r.t, axis=0).T.ravel(),
        "human_frame": np.tile(frames[0] + (r.frames if r.frames is not None else np.arange(n)), len(names))})
        for variant, Q in ((rv, r.Q), (f"{rv}_initial", r.Q_initial))], ignore_index=True)
    tables["retarget_quality"] = pd.DataFrame([{"walk_id": wid, "variant": rv, "robot": rm.name,
                                                "source_variant": row["variant"], **r.quality}])
    return tables


def robot(opts: RetargetOptions) -> tuple:
    """(Pinocchio model, parameters with [robot] and [biped], URDF text, the file that defines it)
    of the options' robot: one of schema/robots/ (or its .toml), or a URDF whose mapping file
    gives the [robot] name and sole half width and the [biped] legs (schema/robots/README.md)."""
    from pipeline.body.human import load_urdf
    if Path(opts.robot).suffix == ".urdf":
        path = Path(opts.robot)
        if not path.exists():
            raise ValueError(f"--robot {path}: no such file")
        if not opts.mapping:
            raise ValueError(f"--robot {path}: a URDF robot needs --mapping with its [robot] and [biped] sections")
        d = resources.read_toml(Path(opts.mapping))
        if "biped" not in d or not isinstance(d.get("model"), dict):
            raise ValueError(f"--mapping {opts.mapping}: a URDF robot's mapping needs [model] (name, "
                             "foot_half_width_m) and [biped] (legs, toe, arm_swing, elbow, knee_deg)")
        urdf = path.read_text()
        model = load_urdf(urdf)
        model.name = d["model"]["name"]
        return model, {"robot": d["model"], "biped": d["biped"]}, urdf, path
    model, params = robots.load(opts.robot)
    path = Path(opts.robot) if Path(opts.robot).suffix == ".toml" else robots.ROBOTS / f"{opts.robot}.toml"
    return model, params, robots.urdf(params), path


def _walk_outputs(derived: Path, opts: RetargetOptions, row: dict, rv: str, uid: str) -> list:
    """One walk's outputs: [(table, file name, rows)] and its MCAP file (a worker's unit: it loads
    the robot and the human walk itself)."""
    from pipeline.store import trajectory
    model, params, urdf, _ = robot(opts)
    rb = bp.of_robot(model, params)
    mapping = load_mapping(opts.mapping, params["robot"]["name"])
    hm, frames, t, Qh, down, target = human_walk(derived, row)
    r = retarget(bp.of_human(hm), rb, mapping, t, Qh, down, target, opts.method, opts.gain_k, opts.tolerance_mm,
                 opts.max_iterations)
    frames = int(frames[0]) + np.arange(len(r.t))     # the robot's own samples (more where it slowed)
    tables = robot_tables(rb, mapping, row, frames, r, opts)
    with timing.part("mcap"):
        mcap = trajectory.mcap_bytes(rb, row, rv, frames, r, urdf, uid, RETARGET_VERSION)
    name = row["walk_id"] if row["variant"] == "stabilized" else uid
    return [(tname, uid, df) for tname, df in tables.items()] + [(None, f"{model.name}/{name}.mcap", mcap)]


def run(derived: Path, opts: RetargetOptions = RetargetOptions(), force: bool = False) -> dict:
    """Retarget every stabilized human walk (``walks`` rows of the options' variants) onto the
    robot, walks shared out over the run's workers (pipeline/stages/parallel.py); a walk that fails is
    recorded in ``stage_failures`` and the others go on."""
    from pipeline import store
    from pipeline.stages import runner
    derived = Path(derived).resolve()
    model, params, urdf, robot_file = robot(opts)
    mapping = load_mapping(opts.mapping, params["robot"]["name"])
    map_file = Path(opts.mapping) if opts.mapping else robots.ROBOTS / f"{mapping.robot}_mapping.toml"
    human = [r for r in store.walks(derived) if r["body_kind"] != "robot"]
    known = sorted({r["variant"] for r in human})
    if human and (missing := [v for v in opts.variants if v not in known]):
        # a variant no walk has would retarget nothing, and drop every trajectory made before
        raise ValueError(f"--variant {missing[0]}: no human walk has it; the variants are {', '.join(known)}")
    rows = [r for r in human if r["variant"] in opts.variants]
    units = []
    for row in rows:
        rv = robot_variant(model.name, row["variant"])
        uid = f"{row['walk_id']}.{rv}"
        ident = {k: row[k] for k in ("walk_id", "variant", "dataset", "body_kind")}
        try:
            key = {"inputs": [store.sha256_file(f) for f in walk_sources(derived, row)], "walk": ident, "options": asdict(opts),
                   "robot": store.sha256_file(robot_file), "mapping": store.sha256_file(map_file),
                   "version": RETARGET_VERSION}
            produce = partial(_walk_outputs, derived, opts, row, rv, uid)
        except ValueError as exc:
            key, produce = {"walk": ident, "options": asdict(opts), "version": RETARGET_VERSION}, runner.failing(exc)
        units.append(runner.Unit(uid, row["dataset"], key, produce, f"walk {row['walk_id']} ({row['variant']})"))
    # only this robot's units are forgotten: another robot's retargets are its own run's
    written, failed = runner.refresh_all(derived, "retarget", units, force, noun="walks", keep={u.uid for u in units},
                                       mine=lambda st: st.get("key", {}).get("options", {}).get("robot") == opts.robot)
    return {"walks": len(rows), "written": written, "failed": failed, "ok": len(rows) - failed, "robot": model.name}
