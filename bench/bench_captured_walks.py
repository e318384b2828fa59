"""Captured walks in MuJoCo (issue 28): every capture of the shipped sample and of ../shared/data
that reaches the stabilize stage, stabilized, retargeted to H7 and replayed. Prints the share of
walks that walk to their end after stabilization (digital human and H7) and before, the H7
retargets' largest slowing and foot slide, and the census of why each fall happened
(``simulation.fall_cause``, pipeline/sim/falls.py), as `bench: name = value unit` lines and tables.
"""
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import ROOT, SHARED, derived_of

sys.path.insert(0, str(ROOT))
# a walk that stands but whose stance feet slid farther than this from their footprints walked
# to its end on skates, not as planned: counted apart (``*_steady_pct``)
STEADY_SLIP_MM = 50.0


def main():
    from pipeline.stages import dynamics, gait, kinematics, retarget, simulate, stabilize
    from pipeline.store import catalog
    with tempfile.TemporaryDirectory() as tmp:
        raw, derived = Path(tmp) / "raw", Path(tmp) / "derived"
        shutil.copytree(ROOT / "raw", raw / "sample")
        if SHARED.exists():
            shutil.copytree(SHARED, raw / "shared", symlinks=True)
        else:
            print(f"  {SHARED} is absent: the sample alone")
        t0 = time.perf_counter()
        derived_of(raw, derived, (kinematics.run, gait.run, dynamics.run, stabilize.run, retarget.run,
                                  lambda d: simulate.run(d, simulate.SimulateOptions(before=True))))
        wall = time.perf_counter() - t0
        con = catalog.connect(derived)
        sims = con.execute("SELECT s.walk_id, s.variant, s.trajectory, s.fell, s.time_to_fall_s, s.fall_cause, "
                           "s.fall_cause_where, s.foot_slip_mm FROM simulation s JOIN walks w USING (walk_id, variant) "
                           "WHERE w.body_kind = 'capture' OR (w.body_kind = 'robot' AND w.walk_id IN "
                           "(SELECT walk_id FROM walks WHERE body_kind = 'capture'))").df()
        rq = con.execute("SELECT max(time_scale) AS scale, max(foot_slide_mm) AS slide FROM retarget_quality "
                         "WHERE walk_id IN (SELECT walk_id FROM walks WHERE body_kind = 'capture')").df().iloc[0]
        judged = con.execute("SELECT count(*) FILTER (WHERE status = 'implausible'), count(*) FROM capture_quality "
                             "WHERE stage = 'retarget'").fetchone()
        judged_h = con.execute("SELECT count(*) FILTER (WHERE status = 'implausible'), count(*) FROM capture_quality "
                               "WHERE stage = 'stabilize'").fetchone()
        moved = con.execute("SELECT max(pelvis_shift_mm), max(trunk_turn_deg) FROM walks WHERE body_kind = 'capture' "
                            "AND variant = 'stabilized'").fetchone()
        verdict = con.execute("SELECT capture_id AS walk_id, stage, status FROM capture_quality WHERE stage IN "
                              "('stabilize', 'retarget')").df()
        con.close()
        human = sims[sims.variant == "stabilized"]
        robot = sims[sims.variant == "h7"]

        def standing(part, which):
            p = part[part.trajectory == which]
            return 100.0 * (~p.fell.astype(bool)).mean() if len(p) else float("nan"), len(p)

        for name, part, stage in (("captured_walks", human, "stabilize"), ("captured_h7_walks", robot, "retarget")):
            after, n = standing(part, "after")
            before, _ = standing(part, "before")
            print(f"bench: {name}_standing_pct = {after:.1f} %")
            print(f"bench: {name}_standing_before_pct = {before:.1f} %")
            print(f"bench: {name}_count = {n} walks")
            p = part[part.trajectory == "after"]
            on_feet = (~p.fell.astype(bool)) & ~(p.foot_slip_mm > STEADY_SLIP_MM)
            steady = 100.0 * on_feet.mean() if len(p) else float("nan")
            print(f"bench: {name}_steady_pct = {steady:.1f} % "
                  f"(standing, feet within {STEADY_SLIP_MM:.0f} mm of their footprints)")
            ok = set(verdict[(verdict.stage == stage) & (verdict.status == "ok")].walk_id)
            plausible, m = standing(part[part.walk_id.isin(ok)], "after")
            print(f"bench: {name}_plausible_standing_pct = {plausible:.1f} % of {m} walks ({stage} ok)")
        print(f"bench: captured_h7_time_scale_max = {rq.scale:.2f}")
        print(f"bench: captured_h7_foot_slide_max_mm = {rq.slide:.1f} mm")
        print(f"bench: captured_h7_retargets_implausible = {judged[0]} of {judged[1]} walks")
        print(f"bench: captured_walks_implausible = {judged_h[0]} of {judged_h[1]} walks")
        print(f"bench: captured_walks_pelvis_shift_max_mm = {moved[0]:.0f} mm")
        print(f"bench: captured_walks_trunk_turn_max_deg = {moved[1]:.1f} deg")
        print(f"bench: captured_walks_run_s = {wall:.0f} s")
        fell = sims[sims.fell.astype(bool)].assign(body=lambda d: d.variant.map({"h7": "h7"}).fillna("human"))
        if len(fell):
            census = fell.groupby(["body", "trajectory", "fall_cause"]).agg(
                walks=("walk_id", "size"), median_fall_s=("time_to_fall_s", "median")).reset_index()
            print(census.to_string(index=False))
            where = fell.groupby(["body", "trajectory", "fall_cause", "fall_cause_where"], dropna=False).size().rename("walks")
            print(where.reset_index().sort_values("walks", ascending=False).head(15).to_string(index=False))
        # walk by walk: which stand, and why the others fell
        per = sims.assign(body=lambda d: d.variant.map({"h7": "h7"}).fillna("human"),
                          result=lambda d: np.where(d.fell.astype(bool), d.fall_cause.fillna("unknown") + " at "
                                                    + d.time_to_fall_s.round(2).astype(str) + " s",
                                                    np.where(d.foot_slip_mm > STEADY_SLIP_MM, "stands, slid "
                                                             + d.foot_slip_mm.round().astype(str) + " mm", "stands")))
        table = per.pivot_table(index="walk_id", columns=["body", "trajectory"], values="result", aggfunc="first")
        print(table.to_string())


if __name__ == "__main__":
    main()
