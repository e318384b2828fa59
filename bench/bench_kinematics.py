"""IK speed and accuracy: ours against OpenSim's InverseKinematicsTool on OpenSim's own gait2354
example (the `opensim` package is installed for the benchmark only: `make bench`).

Prints `bench: name = value unit` lines. One core: BLAS threads are pinned to 1.
"""
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from common import G2354, ROOT, SHARED, best_of, gait2354_folder  # noqa: E402

from pipeline.body import human, markersets
from pipeline.core import (
    calibration,  # noqa: E402
    joint_angles,
)
from pipeline.io import opensim_files
from pipeline.io.c3dfile import read_c3d  # noqa: E402
from pipeline.io.c3dtables import point_tables, subject_parameters  # noqa: E402
from pipeline.stages import fit, kinematics  # noqa: E402

sys.path.insert(0, str(ROOT / "tests"))
import opensim_tools  # noqa: E402 - the tests' OpenSim helpers (imports opensim only when called)


def trc_long(path):
    trc = opensim_files.read_trc(path)
    X = opensim_files.trc_markers_m(trc)
    frames = np.arange(1, X.shape[0] + 1)
    rows = [pd.DataFrame({"frame": frames, "marker": lab, "x_m": X[:, i, 0], "y_m": X[:, i, 1], "z_m": X[:, i, 2]})
            for i, lab in enumerate(trc.labels)]
    return pd.concat(rows, ignore_index=True), trc


def ours_on_gait2354():
    static, _ = trc_long(G2354 / "subject01_static.trc")
    arrays, _ = markersets.marker_arrays(static)
    ms = markersets.load("gait2354")["gait2354"]
    cal = calibration.calibrate(arrays, ms, calibration.SubjectInfo(72.6, "M", 1.80), "subject01")
    model = human.build_model(cal.body)
    walk, trc = trc_long(G2354 / "subject01_walk1.trc")
    rate = trc.rate if hasattr(trc, "rate") else 60.0
    t = (walk["frame"] - 1) / rate
    walk = walk[(t >= 0.4 - 1e-9) & (t <= 1.6 + 1e-9)]          # OpenSim's setup: 0.4-1.6 s
    # OpenSim's IK setup beside the walk: its tasks and weights, as ingest gives them to the walk
    setup = opensim_files.read_setup((G2354 / "subject01_Setup_IK.xml").read_text(), "subject01_Setup_IK.xml")
    inputs = kinematics.marker_inputs({"ik_marker_weights": json.dumps(setup["marker_weights"])},
                                      {"marker_set": "gait2354"}, walk)
    # a 73-frame run takes ~30 ms: the best of many is the stable figure
    best, sol = best_of(lambda: joint_angles.solve_capture(model, walk, rate, **inputs), 40)
    r = sol["residuals"][:, sol["tracked"]]
    each = {lab: float(np.sqrt(np.nanmean(sol["residuals"][:, k] ** 2))) for k, lab in enumerate(sol["labels"])
            if sol["tracked"][k]}
    return len(sol["frames"]) / best, float(np.sqrt(np.nanmean(r ** 2))), float(np.nanmax(r)), each


def opensim_on_gait2354():
    import opensim as osim
    with gait2354_folder() as work:
        osim.ScaleTool("subject01_Setup_Scale.xml").run()
        tool = osim.InverseKinematicsTool("subject01_Setup_IK.xml")
        tool.setResultsDir(str(work))
        dt, _ = best_of(tool.run, 5)
        mot = opensim_files.read_mot(work / "subject01_walk1_ik.mot")
        e = opensim_files.read_mot(next(work.glob("*marker_errors*.sto")))
        each = opensim_tools.marker_rms_m(work / "subject01_simbody.osim", work / "subject01_walk1_ik.mot",
                                          work / "subject01_walk1.trc")
    return len(mot) / dt, float(np.sqrt(np.mean(e["marker_error_RMS"] ** 2))), float(e["marker_error_max"].max()), each


def plugingait_walk(cal_name, motion_name):
    """(model, marker set, motion C3D, its markers): fitted as the fit stage does it (the foot-flat
    option where the calibration's name says so, the shoulders placed on the walk)."""
    pg = SHARED / "plugingait"
    f = read_c3d(pg / f"{cal_name}.c3d")
    mk, _ = point_tables(f, "x", [])
    row = subject_parameters(f)
    g = read_c3d(pg / f"{motion_name}.c3d")
    markers, _ = point_tables(g, "x", [])
    flat = any(k in cal_name for k in ("FlatFoot", "FootFlat", "_FF"))
    cal, _s, _f, ms = fit.fit_subject("s", row, mk, None, fit.FitOptions(mass_kg=row.get("body_mass_kg") or 70.0,
                                                                          flat_foot=flat), walks=[markers])
    return human.build_model(cal.body), ms, g, markers


# the Pinocchio calls of an IK iteration (pipeline/core/ik.py): what a compiled solver costs at least
PINOCCHIO_CALLS = ("computeJointJacobians", "forwardKinematics", "integrate", "difference")


def pinocchio_seconds(run) -> tuple[float, int]:
    """(seconds inside Pinocchio's PINOCCHIO_CALLS during ``run()``, their count): each call timed
    where it is made, so an upper bound (the timer's own cost is counted as Pinocchio's)."""
    import pinocchio as pin
    spent, calls, real = [0.0], [0], {name: getattr(pin, name) for name in PINOCCHIO_CALLS}

    def timed(fn):
        def call(*args):
            t0 = time.perf_counter()
            out = fn(*args)
            spent[0] += time.perf_counter() - t0
            calls[0] += 1
            return out
        return call
    for name, fn in real.items():
        setattr(pin, name, timed(fn))
    try:
        run()
    finally:
        for name, fn in real.items():
            setattr(pin, name, fn)
    return spent[0], calls[0]


def ours_on_plugingait():
    """((frames/s, tracked markers, us a frame, us a frame inside Pinocchio, Pinocchio calls a
    frame, iterations a frame) on the full-body walk FlatFoot-Full, marker RMS per motion trial):
    every Plug-in Gait motion trial of ../shared/data/plugingait/, with its calibration."""
    rms, speed = {}, None
    motions = sorted(p.stem for p in (SHARED / "plugingait").glob("*Motion*.c3d"))
    motions.sort(key=lambda m: m != "PiG_Motion-FlatFoot-Full")      # the speed is timed on the first
    for motion_name in motions:
        model, ms, g, markers = plugingait_walk(motion_name.replace("Motion", "Calibration"), motion_name)
        untracked = joint_angles.untracked_labels(ms)
        run = lambda: joint_angles.solve_capture(model, markers, g.point_rate, untracked=untracked)  # noqa: E731
        if speed is None:
            dt, sol = best_of(run, 10)
            pin_s, pin_calls = min(pinocchio_seconds(run) for _ in range(3))
            speed = (len(sol["frames"]) / dt, int(sol["tracked"].sum()), 1e6 * dt / len(sol["frames"]),
                     1e6 * pin_s / len(sol["frames"]), pin_calls / len(sol["frames"]), float(np.mean(sol["iterations"])))
        else:
            sol = run()
        r = sol["residuals"][:, sol["tracked"]]
        rms[motion_name] = float(np.sqrt(np.nanmean(r ** 2)))
    return speed, rms


def main():
    (fps_pig, n_markers, us_frame, us_pin, calls, iters), rms_pig = ours_on_plugingait()
    print(f"bench: ik_frames_per_s = {fps_pig:.0f} frames/s  (Plug-in Gait full body, {n_markers} tracked markers, "
          f"35-DOF model, filter included, one core)")
    print(f"bench: ik_us_per_frame = {us_frame:.0f} us  ({iters:.2f} iterations a frame)")
    print(f"bench: ik_pinocchio_us_per_frame = {us_pin:.0f} us  ({calls:.1f} calls a frame inside Pinocchio, "
          "timed where made, best of 3; the rest of ik_us_per_frame is Python, NumPy and the bindings' "
          "conversions between them, and the filter)")
    for name, r in rms_pig.items():
        print(f"  {name}: marker RMS {r * 1000:.2f} mm")
    print(f"bench: ik_plugingait_marker_rms_mm = {np.mean(list(rms_pig.values())) * 1000:.2f} mm  "
          f"(mean over {len(rms_pig)} Plug-in Gait motion trials)")
    fps, rms, mx, ours = ours_on_gait2354()
    print(f"bench: ik_gait2354_frames_per_s = {fps:.0f} frames/s")
    print(f"bench: ik_gait2354_marker_rms_mm = {rms * 1000:.1f} mm (max {mx * 1000:.0f} mm)")
    try:
        ofps, orms, omx, theirs = opensim_on_gait2354()
    except ImportError:
        print("bench: opensim not installed (pip install opensim); the comparison is skipped")
        return
    print(f"bench: opensim_ik_frames_per_s = {ofps:.0f} frames/s")
    print(f"bench: opensim_ik_marker_rms_mm = {orms * 1000:.1f} mm (max {omx * 1000:.0f} mm)")
    print(f"bench: ik_vs_opensim_x = {fps / ofps:.1f} x")
    # marker by marker, each model's own fit: the torso's four (the acromia are not rigid against
    # the static) apart from the pelvis and legs
    both = sorted(set(ours) & set(theirs))
    torso = [m for m in both if m in ("Top.Head", "Sternum", "L.Acromium", "R.Acromium")]
    legs = [m for m in both if m not in torso]
    group = lambda d, names: 1000 * float(np.sqrt(np.mean([d[n] ** 2 for n in names])))  # noqa: E731
    print(f"bench: ik_gait2354_legs_marker_rms_mm = {group(ours, legs):.1f} mm  ({len(legs)} pelvis and leg markers)")
    print(f"bench: opensim_ik_legs_marker_rms_mm = {group(theirs, legs):.1f} mm")
    print(f"bench: ik_gait2354_torso_marker_rms_mm = {group(ours, torso):.1f} mm  ({', '.join(torso)})")
    print(f"bench: opensim_ik_torso_marker_rms_mm = {group(theirs, torso):.1f} mm")
    print(f"bench: ik_gait2354_markers_closer_than_opensim = {sum(ours[m] < theirs[m] for m in both)} of {len(both)}")


if __name__ == "__main__":
    main()
