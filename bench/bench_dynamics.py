"""Inverse dynamics + ZMP speed: ours against OpenSim's InverseDynamicsTool on OpenSim's own
gait2354 walk (the `opensim` package is installed for the benchmark only: `make bench`).

Prints `bench: name = value unit` lines. One core: BLAS threads are pinned to 1.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import shutil  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from common import G2354, best_of, gait2354_folder  # noqa: E402

from pipeline.body import human
from pipeline.core import (
    gait_events,
    inverse_dynamics,  # noqa: E402
    zmp,
)
from pipeline.stages import fit, ingest, kinematics


def ours(tmp: Path):
    raw = tmp / "raw" / "opensim" / "subject01"
    raw.mkdir(parents=True)
    for name in ("subject01_static.trc", "subject01_walk1.trc", "subject01_walk1_grf.mot", "subject01_walk1_grf.xml"):
        shutil.copy(G2354 / name, raw)
    (raw / "subject.toml").write_text("mass_kg = 72.6\nheight_m = 1.80\n")
    derived = tmp / "derived"
    ingest.run(tmp / "raw", derived)
    fit.run(derived, raw=tmp / "raw")
    kinematics.run(derived)
    cid, ds = "opensim.subject01.subject01_walk1", "opensim"
    rd = lambda t: pd.read_parquet(derived / "tables" / t / f"dataset={ds}" / f"{cid}.parquet")  # noqa: E731
    model = human.load_urdf(next((derived / "models").glob("*.urdf")))
    angles, pose, plates = rd("joint_angles"), rd("pelvis_pose"), rd("force_plates_point")
    rate = 60.0
    frames, Q = gait_events.configurations_from_tables(model, angles, pose)
    t = (frames - 1) / rate
    keep = (t >= 0.4 - 1e-9) & (t <= 1.6 + 1e-9)          # OpenSim's setup: 0.4-1.6 s
    frames, Q = frames[keep], Q[keep]
    V, A = zmp.velocities(model, Q, 1.0 / rate)
    ids, F, C, T = inverse_dynamics.plate_arrays(plates, frames, rate, 6.0)
    feet = gait_events.foot_points(model, Q)
    carrier = np.full((len(frames), len(ids)), "", dtype=object)
    for plate, side, f_on, f_off, *_ in gait_events.plate_contacts(plates, feet, frames, rate, gait_events.GaitOptions()):
        carrier[(frames >= f_on) & (frames < f_off), ids.index(plate)] = side
    def id_and_zmp():
        tau, fj, base = inverse_dynamics.inverse_dynamics(model, Q, V, A, F, C, T, carrier, [])
        Ft, Mt = zmp.plates_wrench(np.where(carrier[..., None] != "", F, np.nan), C, T)
        return zmp.zmp_of_wrench(*inverse_dynamics.required_from_residual(tau, base, Ft, Mt))

    best, _ = best_of(id_and_zmp, 200)
    return len(frames) / best, len(frames)


def opensim_id():
    import opensim as osim
    with gait2354_folder() as work:
        osim.ScaleTool("subject01_Setup_Scale.xml").run()
        osim.InverseKinematicsTool("subject01_Setup_IK.xml").run()
        dt, _ = best_of(lambda: osim.InverseDynamicsTool("subject01_Setup_InverseDynamics.xml").run(), 3)
        n = len(pd.read_csv(work / "ResultsInverseDynamics" / "inverse_dynamics.sto", sep="\t", skiprows=6))
    return n / dt


def main():
    with tempfile.TemporaryDirectory() as tmp:
        fps, n = ours(Path(tmp))
        print(f"bench: dynamics_frames_per_s = {fps:.0f} frames/s  (RNEA with plate wrenches + residuals + model "
              f"and plate ZMP, 35-DOF model, {n} frames of gait2354 walk1, one core)")
        try:
            ofps = opensim_id()
        except ImportError:
            print("bench: opensim not installed (pip install opensim); the comparison is skipped")
            return
        print(f"bench: opensim_id_frames_per_s = {ofps:.0f} frames/s")
        print(f"bench: id_vs_opensim_x = {fps / ofps:.1f} x")


if __name__ == "__main__":
    main()
