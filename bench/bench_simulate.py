"""Walks replayed in MuJoCo (issue 11): simulated seconds per wall second for the paper's H7
walk (model build, feedforward, the 1 kHz rollout and scoring, on one core), and what every
walk of the sample does in simulation. Prints `bench: name = value unit` lines.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import tempfile  # noqa: E402

from common import best_of, sample_derived  # noqa: E402

from pipeline import store
from pipeline.sim import physics
from pipeline.stages import (
    dynamics,  # noqa: E402
    gait,
    kinematics,
    retarget,
    simulate,
    stabilize,
    synthesize,
)

PAPER = "h7-4steps-default-dt50ms-paper"


def main():
    with tempfile.TemporaryDirectory() as tmp:
        derived = sample_derived(tmp, (kinematics.run, gait.run, dynamics.run, stabilize.run,
                                       lambda d: synthesize.run(d, synthesize.default_specs(d)), retarget.run))
        walks = [(r, simulate.walk(derived, r)) for r in store.walks(derived)]
    for row, (b, mass, _, t, trajs, down, target) in walks:
        for which, Q in trajs.items():
            if Q is None:
                continue
            s = physics.simulate(b, mass, t, Q, down, target).summary
            fell = f"fell at {s['time_to_fall_s']:.2f} s" if s["fell"] else "walked"
            print(f"  {row['walk_id']} ({row['variant']}, {which}): {fell}, CoP {s['cop_rms_mm']:.1f} mm RMS from "
                  f"the plan, slip {s['foot_slip_mm'] or 0:.1f} mm, {s['distance_m']:.3f} of {s['planned_distance_m']:.3f} m, "
                  f"{s['realtime_x']:.1f}x real time")
    row, (b, mass, _, t, trajs, down, target) = next(w for w in walks if w[0]["walk_id"] == PAPER)
    secs, sim = best_of(lambda: physics.simulate(b, mass, t, trajs["after"], down, target), 5)
    before = physics.simulate(b, mass, t, trajs["before"], down, target).summary
    print(f"bench: simulate_realtime_x = {sim.summary['simulated_s'] / secs:.1f} x")
    print(f"bench: simulate_paper_cop_rms_mm = {sim.summary['cop_rms_mm']:.1f} mm")
    print(f"bench: simulate_paper_before_cop_rms_mm = {before['cop_rms_mm']:.1f} mm")
    print(f"bench: simulate_paper_fell = {int(sim.summary['fell'])}")


if __name__ == "__main__":
    main()
