"""The paper's method on the paper's scenario (Kagami & Kuffner §3.4: H7, 4 steps of 280 mm,
swing 0.8 s, double support 0.2 s, dt 50 ms, K 0.6, tolerance 1 mm), its table reproduced; the
faster option on the same scenario; Kajita 2003 preview control as the baseline (bench/preview.py),
all judged by the multi-link ZMP of the resulting motion; and the cost against the step.

Prints `bench: name = value unit` lines. One core: BLAS threads are pinned to 1.
"""
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402

import numpy as np  # noqa: E402
import preview  # noqa: E402
from common import best_of, times_of  # noqa: E402

from pipeline.body import robots
from pipeline.core import (
    biped,  # noqa: E402
    footsteps,
    stabilize,
    zmp,
)

PAPER = {"initial": (28.0, 83.3), 1: (11.8, 31.6), 5: (0.46, 2.1), "ms": 594}


def scenario(b, dt):
    walk = footsteps.plan(b, footsteps.forward(b, steps=4, step_m=0.28, swing_s=0.8, double_s=0.2, dt_s=dt))
    return walk, footsteps.foot_frames(walk.feet)


def run(b, tree, walk, feet, dt, **kw):
    return stabilize.stabilize(b, walk.Q, feet, walk.target, walk.floor_z, dt, tree=tree, **kw)


def preview_walk(b, tree, walk, feet, dt, g):
    """Kajita's cart-table preview control on the same target: the base moved so that the
    multi-link centre of mass follows the cart's (two fixed-point passes for the legs' share)."""
    from scipy.spatial.transform import Rotation
    base_R = Rotation.from_quat(walk.Q[:, 3:7]).as_matrix()
    Q, legs = biped.configurations_on_feet(b, walk.Q[:, :3], base_R, feet, walk.Q)
    _, com = stabilize.link_zmp(tree, Q, dt, walk.floor_z, g)
    cart = preview.com_path(walk.target, dt, float(np.mean(com[:, 2] - walk.floor_z)), x0=com[0, :2])
    base = walk.Q[:, :3].copy()
    for _ in range(3):
        base[:, :2] += cart - com[:, :2]
        Q, legs = biped.configurations_on_feet(b, base, base_R, feet, walk.Q, start=legs)
        z, com = stabilize.link_zmp(tree, Q, dt, walk.floor_z, g)
    return z


def main():
    model, params = robots.load("h7")
    b = biped.of_robot(model, params)
    tree = biped.tree(model)
    g = zmp.gravity(model)
    dt = 0.05
    walk, feet = scenario(b, dt)

    # the shortest of 100 runs (this machine's timings swing by tens of percent), and the median
    times, res = times_of(lambda: run(b, tree, walk, feet, dt, K=0.6, tol_m=1e-3, max_iter=20, method="paper"), 100)
    t = times.min()
    print(f"H7 paper scenario, {len(walk.t)} control points at dt {dt * 1e3:g} ms; ours vs the paper (mean / max mm):")
    for row in res.log:
        ref = PAPER.get("initial" if row["iteration"] == 0 else row["iteration"])
        ref_s = f"   paper {ref[0]:g} / {ref[1]:g}" if ref else ""
        print(f"  iteration {row['iteration']}: {row['mean_mm']:7.2f} / {row['max_mm']:7.2f}{ref_s}")
    print(f"  total {t * 1e3:.1f} ms here; the paper {PAPER['ms']} ms on a Pentium III 733 MHz")
    print(f"bench: stab_paper_ms = {t * 1e3:.1f} ms")
    print(f"bench: stab_paper_median_ms = {np.median(times) * 1e3:.1f} ms")
    print(f"bench: stab_paper_initial_mean_mm = {res.log[0]['mean_mm']:.2f} mm")
    print(f"bench: stab_paper_first_mean_mm = {res.log[1]['mean_mm']:.2f} mm")
    print(f"bench: stab_paper_final_mean_mm = {res.log[-1]['mean_mm']:.3f} mm")
    print(f"bench: stab_paper_final_max_mm = {res.log[-1]['max_mm']:.3f} mm")
    print(f"bench: stab_paper_iterations = {len(res.log) - 1}")

    times, fast = times_of(lambda: run(b, tree, walk, feet, dt, tol_m=1e-4, max_iter=5, method="newton"), 100)
    print(f"bench: stab_best_ms = {times.min() * 1e3:.1f} ms")
    print(f"bench: stab_best_median_ms = {np.median(times) * 1e3:.1f} ms")
    print(f"bench: stab_best_final_mean_mm = {fast.log[-1]['mean_mm']:.3f} mm")
    print(f"bench: stab_best_final_max_mm = {fast.log[-1]['max_mm']:.3f} mm")
    print(f"bench: stab_best_iterations = {len(fast.log) - 1}")

    t, z = best_of(lambda: preview_walk(b, tree, walk, feet, dt, g), 3)
    e = np.linalg.norm(walk.target - z, axis=1)[1:-1] * 1e3
    print(f"bench: preview_paper_mean_mm = {e.mean():.2f} mm")
    print(f"bench: preview_paper_max_mm = {e.max():.2f} mm")
    print(f"bench: preview_paper_ms = {t * 1e3:.1f} ms")

    print("cost against the step (paper's scheme, K 0.6, tolerance 1 mm; the faster option, 0.1 mm):")
    for step in (0.05, 0.01, 0.005, 0.001):
        w, f = scenario(b, step)
        tp, rp = best_of(lambda: run(b, tree, w, f, step, K=0.6, tol_m=1e-3, max_iter=20, method="paper"), 3)
        tb, rb = best_of(lambda: run(b, tree, w, f, step, tol_m=1e-4, max_iter=5, method="newton"), 3)
        name = f"{step * 1e3:g}ms"
        print(f"  dt {name}: {len(w.t)} points; paper {tp * 1e3:.1f} ms, {len(rp.log) - 1} iterations, "
              f"final {rp.log[-1]['mean_mm']:.3f} / {rp.log[-1]['max_mm']:.3f} mm; newton {tb * 1e3:.1f} ms, "
              f"{len(rb.log) - 1} iterations, {rb.log[-1]['mean_mm']:.3f} / {rb.log[-1]['max_mm']:.3f} mm")
        print(f"bench: stab_paper_ms_dt{name} = {tp * 1e3:.1f} ms")
        print(f"bench: stab_paper_us_per_point_dt{name} = {tp * 1e6 / len(w.t) / (len(rp.log)):.2f} us")
        if step == 0.005:
            print(f"bench: stab_paper_dt5ms_final_mean_mm = {rp.log[-1]['mean_mm']:.3f} mm")
            print(f"bench: stab_paper_dt5ms_iterations = {len(rp.log) - 1}")


if __name__ == "__main__":
    t0 = time.perf_counter()
    main()
    print(f"(bench_stabilize took {time.perf_counter() - t0:.0f} s)")
