"""docs/validation.md: how far gaitware's joint angles and moments are from the references a
DERIVED holds (the ``validation`` table: Vicon Plug-in Gait's own outputs, OpenSim's), rendered
by ``gaitware docs --validation DERIVED`` so that the page is never written by hand."""
from __future__ import annotations

import pandas as pd

SUMMARY_SQL = """
SELECT v.reference, v.quantity, v.joint, v.dof, v.plane, any_value(v.units) AS units,
       count(DISTINCT v.capture_id) AS captures,
       round(median(v.rms), 3) AS rms_median, round(max(v.rms), 3) AS rms_worst,
       round(median(v.corr), 3) AS corr_median
FROM validation v WHERE v.phase IS DISTINCT FROM 'model'
GROUP BY ALL ORDER BY v.reference, v.quantity, v.joint, v.dof
"""

MODEL_SQL = """
SELECT v.capture_id AS fitted_on, v.quantity, v.joint, v.dof, v.units, round(v.ours_mean, 4) AS ours,
       round(v.reference_mean, 4) AS opensim, round(v.mean_diff, 4) AS difference
FROM validation v
WHERE v.phase = 'model' ORDER BY v.capture_id, v.quantity, v.joint, v.dof
"""

CAPTURES_SQL = """
SELECT v.capture_id, v.reference, v.quantity, any_value(v.units) AS units, count(*) AS dofs,
       round(median(v.rms), 3) AS rms_median, round(max(v.rms), 3) AS rms_worst,
       coalesce(any_value(q.status), 'not judged') AS quality
FROM validation v
LEFT JOIN (SELECT capture_id, CASE WHEN bool_or(status = 'failed') THEN 'failed'
                                  WHEN bool_or(status = 'implausible') THEN 'implausible' ELSE 'ok' END AS status
           FROM capture_quality GROUP BY capture_id) q USING (capture_id)
WHERE v.phase IS DISTINCT FROM 'model'
GROUP BY ALL ORDER BY v.reference, v.quantity, v.capture_id
"""


def markdown_table(df: pd.DataFrame) -> str:
    """A DataFrame as a Markdown table (missing values blank)."""
    def cell(v) -> str:
        return "" if v is None or (isinstance(v, float) and v != v) else f"{v:g}" if isinstance(v, float) else str(v)
    rows = [" | ".join(map(str, df.columns)), " | ".join("---" for _ in df.columns)]
    rows += [" | ".join(cell(v) for v in r) for r in df.itertuples(index=False)]
    return "\n".join(f"| {r} |" for r in rows)


def markdown(con, source: str) -> str:
    """The page for the database on ``con`` (``source``: what it was made from, for the header)."""
    summary = con.execute(SUMMARY_SQL).df()
    captures = con.execute(CAPTURES_SQL).df()
    models = con.execute(MODEL_SQL).df()
    lines = ["# Validation", "",
             "Rendered by `gaitware docs --validation DERIVED` from that database's `validation` table; not",
             "edited by hand. Each row of `validation` compares one capture's joint angle or moment with a",
             "reference's own output for it (Vicon Plug-in Gait: `vicon_pig`; OpenSim's inverse kinematics and",
             "dynamics beside a walk: `opensim`), over the frames both have",
             "(moments: over stance). How the comparison is made: [methods/kinematics.md](methods/kinematics.md),",
             "[methods/dynamics.md](methods/dynamics.md).", "",
             f"Made from: {source}; {summary['captures'].max() if len(summary) else 0} captures at most per DOF.", ""]
    if summary.empty and models.empty:
        return "\n".join(lines + ["This database has no validation rows.", ""])
    if len(summary):
        lines += ["## Per DOF", "", "RMS and correlation over the captures (median, and the worst RMS).", "",
                  markdown_table(summary), "",
                  "## Per capture", "",
                  "A capture that `capture_quality` calls implausible or failed is listed as such: its numbers are",
                  "there and wrong-looking ([quality.md](quality.md)).", "",
                  markdown_table(captures), ""]
    if len(models):
        lines += ["## Fitted segments against OpenSim's scaled model", "",
                  "Where OpenSim's ScaleTool has written its model of a subject beside the setup, the fit stage",
                  "sets our segments beside it (`phase = 'model'`, on the capture the body was fitted on): masses",
                  "(kg), lengths between joint centres with the legs straight (m), and each hip, knee and ankle",
                  "centre in our parent segment's frame (m; x anterior, y superior, z right) once OpenSim's parent",
                  "body is laid onto our segment by the markers both models carry on it.", "",
                  markdown_table(models), ""]
    return "\n".join(lines)
