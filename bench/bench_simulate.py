"""Walks replayed in MuJoCo (issue 11): simulated seconds per wall second for the paper's H7
walk (model build, feedforward, the 1 kHz rollout and scoring, on one core), MuJoCo's own
rollout of that walk alone and its step by part (MuJoCo's timers), and what every walk of the
sample does in simulation. Prints `bench: name = value unit` lines.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import tempfile  # noqa: E402
import time  # noqa: E402

import mujoco  # noqa: E402
from common import best_of, sample_derived  # noqa: E402
from mujoco import rollout  # noqa: E402

from pipeline import store
from pipeline.sim import mjcf, physics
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
# MuJoCo's step timers, by what they time (the position stage's five parts, then the others);
# what they leave out of a step (sensors, accelerations, checks) is printed as "other"
PARTS = {"kinematics": "POS_KINEMATICS", "inertia": "POS_INERTIA", "collision": "POS_COLLISION",
         "constraint_rows": "POS_MAKE", "constraint_project": "POS_PROJECT", "velocity": "VELOCITY",
         "actuation": "ACTUATION", "constraint_solve": "CONSTRAINT", "advance": "ADVANCE"}


def rollout_inputs(run) -> tuple:
    """(model, initial state, controls) that ``run()`` hands to MuJoCo's rollout (its last call)."""
    seen, real = {}, rollout.rollout

    def spy(model, data, state0, ctrl, **kw):
        seen.update(model=model, state0=state0.copy(), ctrl=ctrl.copy())
        return real(model, data, state0, ctrl, **kw)
    rollout.rollout = spy
    try:
        run()
    finally:
        rollout.rollout = real
    return seen["model"], seen["state0"], seen["ctrl"]


def step_parts(model, state0, ctrl) -> tuple[float, dict, float]:
    """(the rollout's best wall time s of 5, us per physics step of each of PARTS, of the rest
    ("other") and of the whole step, from MuJoCo's timers in the fastest run, steps): the
    physics alone, in C."""
    best, timers = None, None
    for _ in range(5):
        data = mujoco.MjData(model)          # its timers count this run's steps only
        t0 = time.perf_counter()
        rollout.rollout(model, data, state0, ctrl)
        secs = time.perf_counter() - t0
        if best is None or secs < best:
            best, timers = secs, data.timer
    step = timers[mujoco.mjtTimer.mjTIMER_STEP]
    us = {name: 1e6 * timers[getattr(mujoco.mjtTimer, f"mjTIMER_{t}")].duration / step.number for name, t in PARTS.items()}
    us["other"] = 1e6 * step.duration / step.number - sum(us.values())
    us["step"] = 1e6 * step.duration / step.number
    return best, us, step.number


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
    # how far the replay is from the physics alone: MuJoCo's rollout of the same walk, by part
    roll, us, steps = step_parts(*rollout_inputs(lambda: physics.simulate(b, mass, t, trajs["after"], down, target)))
    print(f"bench: simulate_rollout_realtime_x = {steps * mjcf.TIMESTEP_S / roll:.1f} x  "
          f"(MuJoCo's rollout alone, {steps} steps at 1 kHz)")
    print(f"bench: simulate_outside_rollout_pct = {100 * (secs - roll) / secs:.0f} %  "
          "(model build, feedforward, scoring)")
    print(f"bench: simulate_step_us = {us.pop('step'):.1f} us")
    for name, v in us.items():
        print(f"bench: simulate_step_{name}_us = {v:.1f} us")
    print(f"bench: simulate_paper_cop_rms_mm = {sim.summary['cop_rms_mm']:.1f} mm")
    print(f"bench: simulate_paper_before_cop_rms_mm = {before['cop_rms_mm']:.1f} mm")
    print(f"bench: simulate_paper_fell = {int(sim.summary['fell'])}")


if __name__ == "__main__":
    main()
