"""Captured walks stabilized (issue 7): frames per second over the shipped sample's captures,
every iteration included, on one core; and the synthesized bodies' walks and stairs.

Prints `bench: name = value unit` lines. One core: BLAS threads are pinned to 1.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import tempfile  # noqa: E402
import time  # noqa: E402

from common import best_of, sample_derived  # noqa: E402

from pipeline import store
from pipeline.body import human
from pipeline.core import (
    biped,  # noqa: E402
    phantom,
    retime,
)
from pipeline.stages import gait, kinematics, synthesize


def main():
    with tempfile.TemporaryDirectory() as tmp:
        derived = sample_derived(tmp, (kinematics.run, gait.run))
        subjects = store.fitted_subjects(derived)
        import pandas as pd
        caps = pd.read_parquet(derived / "tables" / "captures" / "captures.parquet")
        jobs = []
        for r in caps.to_dict("records"):
            key = r["subject_id"]
            if r["kind"] != "dynamic" or key not in subjects:
                continue
            t = {n: store.read(derived, n, r["dataset"], r["capture_id"]) for n in ("joint_angles", "pelvis_pose", "gait_events")}
            if any(v is None for v in t.values()):
                continue
            model = human.load_urdf(derived / subjects[key]["model_path"])
            jobs.append((model, r, t))
        opts = retime.StabilizeOptions()

        def run_all():
            out = []
            for model, r, t in jobs:
                out.append(retime.analyse(model, r["capture_id"], r["point_rate_hz"], t["joint_angles"],
                                          t["pelvis_pose"], t["gait_events"], opts, "s")["walks"])
            return out

        secs, walks = best_of(run_all, 3)
        frames = sum(int(w.samples.iloc[0]) for w in walks)
        iters = sum(int(w.iterations.iloc[0]) for w in walks)
        for w in walks:
            r = w.iloc[0]
            print(f"  {r.walk_id}: {r.samples} frames, {r.initial_mean_mm:.1f} -> {r.final_mean_mm:.2f} mm mean "
                  f"({r.initial_max_mm:.0f} -> {r.final_max_mm:.2f} max) in {r.iterations} iterations")
        print(f"bench: stabilize_frames_per_s = {frames / secs:.0f} frames/s")
        print(f"bench: stabilize_iterations = {iters}")

    for height, mass in ((1.2, 25.0), (1.9, 95.0)):
        spec = synthesize.WalkSpec("generic", height_m=height, mass_kg=mass, sex="M")
        model = human.build_model(phantom.phantom_body(height, mass, "M", subject_id=spec.label()))
        b = biped.of_human(model)
        secs, t = best_of(lambda: synthesize.synthesize(model, b, spec, "generic"), 3)
        w = t["walks"].iloc[0]
        print(f"bench: synthesize_{height:g}m_ms = {secs * 1e3:.0f} ms")
        print(f"  {spec.label()}: {w.samples} samples, {w.final_mean_mm:.2f} mm mean after {w.iterations} iterations")


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"(bench_walks took {time.perf_counter() - t0:.0f} s)")
