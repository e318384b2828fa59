"""Stabilized human walks retargeted to H7 (issue 8): retarget + re-stabilize frames per second
over every stabilized walk of the shipped sample, on one core, and what each walk cost
(retarget_quality). Prints `bench: name = value unit` lines. BLAS threads are pinned to 1.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import tempfile  # noqa: E402

from common import best_of, sample_derived  # noqa: E402

from pipeline import store
from pipeline.body import robots
from pipeline.core import (
    biped,  # noqa: E402
    retargeting,
)
from pipeline.stages import dynamics, gait, kinematics, retarget, stabilize, synthesize
from pipeline.store import trajectory


def main():
    with tempfile.TemporaryDirectory() as tmp:
        derived = sample_derived(tmp, (kinematics.run, gait.run, dynamics.run, stabilize.run,
                                       lambda d: synthesize.run(d, synthesize.default_specs(d))))
        rows = [r for r in store.walks(derived) if r["body_kind"] != "robot" and r["variant"] == "stabilized"]
        walks = [(r, retarget.human_walk(derived, r)) for r in rows]
    model, params = robots.load("h7")
    rb = biped.of_robot(model, params)
    mapping = retargeting.load_mapping()
    humans = {id(w): biped.of_human(w[0]) for _, w in walks}

    def run_all():
        return [retargeting.retarget(humans[id(w)], rb, mapping, w[2], w[3], w[4], w[5]) for _, w in walks]

    secs, results = best_of(run_all, 3)
    frames = sum(len(r.t) for r in results)
    for (row, _), r in zip(walks, results):
        q = r.quality
        print(f"  {row['walk_id']}: {q['frames']} frames, k = {q['scale']:.3f}, time x{q['time_scale']:.2f}, "
              f"ZMP {q['initial_mean_mm']:.1f} -> {q['final_mean_mm']:.2f} mm mean ({q['final_max_mm']:.2f} max) in "
              f"{q['iterations']} iterations, margin {q['min_margin_mm']:.1f} mm, slide {q['foot_slide_mm']:.2g} mm, "
              f"penetration {q['penetration_mm']:.2g} mm, clamps {q['clamps']}, limit violations "
              f"{q['limit_violations']}, speed {q['max_velocity_ratio']:.2f} of the limit, corr hip/knee/ankle "
              f"{q['corr_hip']:.3f}/{q['corr_knee']:.3f}/{q['corr_ankle']:.3f}")
    print(f"bench: retarget_frames_per_s = {frames / secs:.0f} frames/s")
    print(f"bench: retarget_walks = {len(results)}")
    urdf = robots.urdf(params)
    mcap_s, _ = best_of(lambda: [trajectory.mcap_bytes(rb, row, "h7", w[1], r, urdf, "bench", retarget.RETARGET_VERSION)
                                 for (row, w), r in zip(walks, results)], 3)
    print(f"bench: retarget_mcap_frames_per_s = {frames / mcap_s:.0f} frames/s")
    worst = min(min(r.quality[f"corr_{c}"] for c in ("hip", "knee", "ankle")) for r in results)
    print(f"bench: retarget_corr_sagittal_min = {worst:.3f}")
    print(f"bench: retarget_foot_slide_max_mm = {max(r.quality['foot_slide_mm'] for r in results):.2g} mm")


if __name__ == "__main__":
    main()
