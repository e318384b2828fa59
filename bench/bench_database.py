"""Coverage of real gait databases (issue 21): every capture under ../shared/data, as it lies there
(a folder of several people, subject folders, vendor sample folders, an OpenSim pipeline folder,
format samples), run through ingest -> fit -> kinematics -> gait -> dynamics. Of the dynamic
captures that carry a known marker set (their labels, as the lab spells them, fit a set's
walk), the share that get joint loads with every stage ok in capture_quality. Prints
`bench: database_coverage_pct = N %`, then per dataset: captures -> subjects -> fitted ->
kinematics -> dynamics ok / implausible.
"""
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
from common import ROOT, SHARED, derived_of

sys.path.insert(0, str(ROOT))


def main():
    from pipeline.body import markersets
    from pipeline.stages import dynamics, gait, kinematics
    from pipeline.store import catalog, quality
    if not SHARED.exists():
        print(f"bench: database_coverage skipped: {SHARED} is absent")
        return
    with tempfile.TemporaryDirectory() as tmp:
        derived = Path(tmp) / "derived"
        t0 = time.perf_counter()
        derived_of(SHARED, derived, (kinematics.run, gait.run, dynamics.run))
        wall = time.perf_counter() - t0
        con = catalog.connect(derived)
        caps = con.execute("SELECT capture_id, dataset, relpath, subject_id, status, kind FROM captures").df()
        cq = con.execute("SELECT capture_id, stage, status, reasons FROM capture_quality").df()
        subs = con.execute("SELECT subject_id, status FROM subjects").df()
        loads = set(con.execute("SELECT DISTINCT walk_id AS capture_id FROM joint_loads WHERE variant = 'as_measured' AND known")
                    .df().capture_id)
        # the labels each dynamic capture shows at all (markersets.present_labels with share 0), in one query
        seen = con.execute("SELECT capture_id, list(DISTINCT marker) AS labels FROM markers JOIN captures USING "
                           "(capture_id) WHERE status = 'ok' AND kind = 'dynamic' AND x_m IS NOT NULL AND y_m IS NOT "
                           "NULL AND z_m IS NOT NULL GROUP BY capture_id").fetchall()
        status = quality.summary(con).set_index("capture_id").status
        con.close()
        sets = markersets.load()
        known = set()
        for cid, labels in seen:
            try:
                markersets.identify(set(labels), sets, dynamic=True)
                known.add(cid)
            except markersets.MarkerSetError:
                pass
        ok = {c for c in known & loads if status.get(c) == "ok"}
        implausible = {c for c in known & loads if status.get(c) == "implausible"}
        print(f"bench: database_coverage_pct = {100 * len(ok) / max(len(known), 1):.1f} %")
        print(f"bench: database_dynamic_known_set_captures = {len(known)} captures")
        print(f"bench: database_run_s = {wall:.0f} s")
        # per dataset (the format corpus per collection): what got how far
        caps["group"] = caps.relpath.map(lambda p: "/".join(p.split("/")[:2]) if p.startswith("formats/") else p.split("/")[0])
        stage_ok = lambda s: set(cq[(cq.stage == s) & (cq.status != "failed")].capture_id)  # noqa: E731
        fitted = set(subs[subs.status == "ok"].subject_id)
        rows = []
        for g, part in caps.groupby("group"):
            dyn = part[(part.status == "ok") & (part.kind == "dynamic")]
            ids = set(dyn.capture_id)
            rows.append({"dataset": g, "captures": len(part), "read": int((part.status == "ok").sum()),
                         "subjects": part.subject_id.nunique(), "fitted": len(set(part.subject_id) & fitted),
                         "walks": len(ids), "known_set": len(ids & known), "kinematics": len(ids & stage_ok("kinematics")),
                         "dynamics_ok": len(ids & ok), "implausible": len(ids & implausible)})
        table = pd.DataFrame(rows)
        total = table.drop(columns="dataset").sum().to_dict() | {"dataset": "all"}
        print(pd.concat([table, pd.DataFrame([total])], ignore_index=True).to_string(index=False))
        # why the others did not: the first stage that is not ok, and the gist of its reason
        order = {s: i for i, s in enumerate(quality.STAGES)}
        bad = cq[cq.capture_id.isin(known - ok) & (cq.status != "ok")].assign(o=lambda d: d.stage.map(order))
        first = bad.sort_values("o").groupby("capture_id").head(1)
        gist = first.reasons.str.replace(r"^.*?is not fitted: [^:]*: ", "", regex=True).str.split(r"[;(]").str[0].str[:70]
        why = first.assign(gist=gist).groupby(["stage", "status", "gist"]).size().rename("walks").reset_index()
        print(why.sort_values("walks", ascending=False).to_string(index=False))


if __name__ == "__main__":
    main()
