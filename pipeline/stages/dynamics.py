"""The dynamics stage."""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import store
from pipeline.body import human
from pipeline.core.inverse_dynamics import DynamicsOptions, analyse, moment_validation
from pipeline.stages.runner import Stage

DYNAMICS_VERSION = "12"


TABLES = ("zmp", "zmp_agreement", "joint_loads", "residuals", "residual_summary", "stability")
STAGE = Stage("dynamics", DYNAMICS_VERSION,
              reads=("joint_angles", "pelvis_pose", "force_plates_point", "force_plates", "plates", "model_outputs",
                     "gait_events", "kinematics_quality"),
              writes=(*TABLES, "validation", "stage_failures"))


def trunk_tracked(quality: pd.DataFrame | None) -> bool | None:
    """Whether the torso had markers, from a capture's ``kinematics_quality`` (its
    ``neutral_segments``); None without that table."""
    if quality is None or quality.empty:
        return None
    neutral = quality["neutral_segments"].dropna()
    return not (len(neutral) and "torso" in str(neutral.iloc[0]).split(", "))


def run(derived: Path, opts: DynamicsOptions = DynamicsOptions(), force: bool = False) -> dict:
    from pipeline.body import loads as carried
    from pipeline.stages import runner
    variants = [None] + [carried.parse(x) for x in opts.loads]

    def work(row, sub, t):
        cid = row["capture_id"]
        model = human.load_urdf(Path(derived).resolve() / sub["model_path"])
        seg = store.read(Path(derived).resolve(), "segments", row["dataset"], store.safe_name(sub["subject_id"]))
        lengths = dict(zip(seg["segment"], seg["length_m"])) if seg is not None else {}
        files = []
        trunk = trunk_tracked(t["kinematics_quality"])
        for load in variants:
            out = analyse(model, cid, row["point_rate_hz"], t["joint_angles"], t["pelvis_pose"],
                          t["force_plates_point"], t["force_plates"], t["plates"], opts, sub["mass_kg"], load, lengths,
                          t["gait_events"], trunk)
            fname = cid if load is None else f"{cid}.{load.name}"
            files += [(name, fname, out[name]) for name in TABLES]
            if load is None:
                # beside the kinematics stage's rows for the same capture: one `validation` table
                files.append(("validation", f"{cid}.kinetics",
                              moment_validation(cid, out["joint_loads"], t["model_outputs"], sub["mass_kg"],
                                                out["stability"])))
        return files

    summary = runner.run(derived, STAGE.name, DYNAMICS_VERSION, asdict(opts), ("pelvis_pose", "force_plates_point"),
                         STAGE.reads, work, force)
    if opts.refit_masses:
        summary["refits"] = refit_masses(Path(derived).resolve(), opts)
    else:   # a refit from an earlier run no longer matches what was just computed
        for p in (Path(derived).resolve() / "tables").rglob("*.refit*.parquet"):
            p.unlink()
    return summary


def refit_masses(derived: Path, opts: DynamicsOptions) -> list:
    """Per subject: refit the segment masses on every loaded, fully known frame of its captures
    (pipeline.body.massfit), write the refitted ``segments`` (masses = refit) and each capture's
    dynamics again as the ``refit_masses`` variant. Returns one report per subject."""
    from pipeline.body import massfit
    reports = []
    caps = store.read_file(store.captures_path(derived))
    for sid, sub in store.fitted_subjects(derived).items():
        rows = [r for r in caps.to_dict("records") if r["subject_id"] == sid
                and store.table_path(derived, "pelvis_pose", r["dataset"], r["capture_id"]).exists()
                and store.table_path(derived, "force_plates_point", r["dataset"], r["capture_id"]).exists()]
        if not rows:
            continue
        model = human.load_urdf(derived / sub["model_path"])
        ds = rows[0]["dataset"]
        seg = store.read(derived, "segments", ds, store.safe_name(sid))
        lengths = dict(zip(seg["segment"], seg["length_m"]))
        segments = massfit.segment_joints(model, list(seg["segment"]))
        inputs, samples = {}, []
        for r in rows:
            t = {name: store.read(derived, name, r["dataset"], r["capture_id"]) for name in
                 ("joint_angles", "pelvis_pose", "force_plates_point", "force_plates", "plates", "gait_events")}
            out = analyse(model, r["capture_id"], r["point_rate_hz"], t["joint_angles"], t["pelvis_pose"],
                          t["force_plates_point"], t["force_plates"], t["plates"], opts, sub["mass_kg"],
                          events=t["gait_events"])
            a = out["_arrays"]
            use = out["residuals"]["known"].to_numpy() & np.isfinite(a["tau"]).all(axis=1)
            use[:3] = use[-3:] = False            # the differences' ends
            if use.sum() > 10:
                samples.append((a["Q"][use], a["V"][use], a["A"][use], a["tau"][use, :6]))
            inputs[r["capture_id"]] = (r, t)
        if not samples:
            continue
        fit = massfit.refit(model, samples, segments, lengths, float(sub["mass_kg"]))
        refitted = massfit.apply(model, fit, segments)
        for cid, (r, t) in inputs.items():
            out = analyse(refitted, cid, r["point_rate_hz"], t["joint_angles"], t["pelvis_pose"], t["force_plates_point"],
                          t["force_plates"], t["plates"], opts, sub["mass_kg"], events=t["gait_events"])
            for name in TABLES:
                out[name]["variant"] = "refit_masses"
                store.write_table(derived, name, r["dataset"], f"{cid}.refit_masses", out[name])
        new = seg.copy()
        new["masses"] = "refit"
        new["mass_kg"] = new["segment"].map(fit.masses)
        for axis, k in (("com_x_m", 0), ("com_y_m", 1), ("com_z_m", 2)):
            new[axis] = [fit.coms[s][k] for s in new["segment"]]
        store.write_table(derived, "segments", ds, f"{store.safe_name(sid)}.refit", new)
        reports.append({"subject_id": sid, "frames": fit.frames, "rms_before_n": fit.rms_before,
                        "rms_after_n": fit.rms_after, "scale": fit.scale})
    return reports
