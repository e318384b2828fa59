"""The reports (issue 24): the shared Plug-in Gait captures measured (ingest to dynamics), then
every page written against the reference of everyone in them (the grids, the scores, the
index), and one comparison of two subjects with its SPM tests. Prints `bench: name = value unit`.
"""
import shutil
import tempfile
import time
from pathlib import Path

from common import SHARED, derived_of

from pipeline import report
from pipeline.stages import dynamics, gait, kinematics, parallel
from pipeline.store import catalog


def main():
    if not (SHARED / "plugingait").exists():
        print(f"bench: {SHARED / 'plugingait'} is absent: the report benchmark is skipped")
        return
    with tempfile.TemporaryDirectory() as tmp:
        raw, derived, out = Path(tmp) / "raw", Path(tmp) / "derived", Path(tmp) / "reports"
        shutil.copytree(SHARED / "plugingait", raw / "plugingait")
        derived_of(raw, derived, (kinematics.run, gait.run, dynamics.run))
        t0 = time.perf_counter()
        s = report.build(derived, out, "everyone")          # in this process: one worker
        wall = time.perf_counter() - t0
        t0 = time.perf_counter()
        with parallel.settings(2):                          # as gaitware report does on two cores
            report.build(derived, Path(tmp) / "reports_2w", "everyone")
        wall_2w = time.perf_counter() - t0
        con = catalog.connect(derived)
        gps = con.execute("SELECT median(score_deg), count(*) FROM gait_scores WHERE side = 'overall' AND "
                          "variable = 'GPS'").fetchone()
        two = [r[0] for r in con.execute("SELECT subject_id FROM captures WHERE kind = 'dynamic' AND status = 'ok' "
                                         "GROUP BY 1 ORDER BY count(*) DESC, 1 LIMIT 2").fetchall()]
        con.close()
        t0 = time.perf_counter()
        report.compare(derived, out, f"subject={two[0]}", f"subject={two[1]}", include_implausible=True)
        compare_s = time.perf_counter() - t0
    print(f"bench: report_captures = {s['captures']} capture pages")
    print(f"bench: report_s_per_capture = {wall / max(s['captures'], 1):.2f} s  (a capture page with its grids, "
          f"the reference and scores computed once, the index; shared Plug-in Gait captures)")
    print(f"bench: report_s_per_capture_2w = {wall_2w / max(s['captures'], 1):.2f} s  (the same on two worker "
          f"processes, their start included)")
    print(f"bench: report_gps_median_deg = {gps[0]:.1f} deg over {gps[1]} captures (against everyone in them)")
    print(f"bench: report_compare_s = {compare_s:.2f} s  (two subjects, six curves, their SPM tests)")


if __name__ == "__main__":
    main()
