"""Reference groups from the database and the gait scores against them (``gaitware report
--reference NAME``): the ``reference_curves`` and ``gait_scores`` tables (pipeline/core/gait_scores.py).

A reference is a named selection, ``schema/references/<name>.toml`` (its ``where``: an SQL
condition over ``captures c`` joined with ``subjects s``), or that condition typed in place of
a name. Its members are the dynamic captures ok at ingest that it selects, less the
implausible ones (pipeline/store/quality.py); it needs ``gait_scores.MIN_SUBJECTS`` subjects.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import pandas as pd

from pipeline import store
from pipeline.core import gait_scores
from pipeline.io import resources
from pipeline.store import catalog, quality, schema

REFERENCES = Path(__file__).resolve().parents[2] / "schema" / "references"


def references() -> dict:
    """name -> {"description", "where"} of every schema/references/<name>.toml."""
    return {p.stem: resources.read_toml(p) for p in sorted(REFERENCES.glob("*.toml"))}


TABLES = ("reference_curves", "gait_scores")     # what a reference writes (write_tables)


def resolve(text: str) -> tuple[str, str]:
    """(name, SQL condition) of ``--reference`` TEXT: a named reference, else the condition
    itself, named ``custom_<8 hex digits of its hash>`` (two conditions keep two names)."""
    named = references()
    if text in named:
        return text, named[text]["where"]
    if text.isidentifier():
        raise ValueError(f"--reference {text!r}: no schema/references/{text}.toml (named: {', '.join(named)}); "
                         "or give an SQL condition over captures c and subjects s, e.g. \"s.height_m > 1.5\"")
    return f"custom_{hashlib.sha256(text.encode()).hexdigest()[:8]}", text


def members(con, where: str) -> pd.DataFrame:
    """capture_id, subject_id of the reference's plausible dynamic captures."""
    try:
        picked = con.execute("SELECT DISTINCT c.capture_id, c.subject_id FROM captures c LEFT JOIN subjects s "
                             f"USING (subject_id) WHERE c.kind = 'dynamic' AND c.status = 'ok' AND ({where})").df()
    except Exception as e:  # noqa: BLE001 - DuckDB raises a family of errors for a bad condition
        raise ValueError(f"--reference: the condition {where!r} does not run over captures c and subjects s: "
                         f"{str(e).splitlines()[0]}") from e
    bad = set(quality.summary(con).query("status != 'ok'").capture_id)
    return picked[~picked.capture_id.isin(bad)].reset_index(drop=True)


def variable_curves(con, ids) -> pd.DataFrame:
    """``gait_scores.baker_variables`` of the captures' cycle curves, with their subject_id (only
    the nine variables' rows at Baker's 51 points are read)."""
    keys = sorted({(j.format(s=s), d) for _, j, d in gait_scores.VARIABLES for s in "lr"})
    rows = con.execute("SELECT k.*, c.subject_id FROM cycle_curves k JOIN captures c USING (capture_id) WHERE "
                       "k.capture_id IN (SELECT unnest(?)) AND k.pct % 2 = 0 AND k.joint || '/' || k.dof IN "
                       "(SELECT unnest(?))", [list(ids), [f"{j}/{d}" for j, d in keys]]).df()
    return gait_scores.baker_variables(rows)


def compute(con, text: str) -> dict:
    """The reference's curves and every dynamic capture's scores against it:
    {"name", "where", "subjects" (those whose cycles make the curves), "curves" (reference_curves
    rows: the points MIN_SUBJECTS subjects have at least), "scores" (gait_scores rows),
    "foot_off_pct" (its mean foot off, % of the cycle), "note" (why there are none, else None)}."""
    name, where = resolve(text)
    group = members(con, where)
    out = {"name": name, "where": where, "subjects": [], "curves": pd.DataFrame(), "scores": pd.DataFrame(),
           "note": None, "foot_off_pct": None}
    # every walk is scored, an implausible one too (its page says so beside its GPS); the
    # reference's own cycles are among them
    walked = variable_curves(con, con.execute("SELECT capture_id FROM captures WHERE kind = 'dynamic' AND status = 'ok'")
                             .df().capture_id)
    theirs = walked[walked.capture_id.isin(group.capture_id)]
    out["subjects"] = sorted(theirs.subject_id.dropna().unique())
    ref = gait_scores.reference(theirs) if len(theirs) else pd.DataFrame(columns=["variable", "pct", "subjects"])
    ref = ref[ref.subjects >= gait_scores.MIN_SUBJECTS]
    if ref.empty:
        out["note"] = (f"reference {name!r} ({where}) has {len(out['subjects'])} subject(s) with plausible walks "
                       f"and gait cycles; a reference needs at least {gait_scores.MIN_SUBJECTS}: no band and no scores")
        return out
    # the reference's foot off, each subject weighted once as its curves are
    out["foot_off_pct"] = con.execute("SELECT avg(p) FROM (SELECT c.subject_id, avg(g.stance_pct) AS p FROM gait_cycles g "
                                      "JOIN captures c USING (capture_id) WHERE g.capture_id IN (SELECT unnest(?)) "
                                      "GROUP BY 1)", [list(theirs.capture_id.unique())]).fetchone()[0]
    scored = [gait_scores.scores(c, ref).assign(capture_id=cid) for cid, c in walked.groupby("capture_id")]
    out["curves"] = ref.assign(reference=name)
    out["scores"] = pd.concat(scored, ignore_index=True).assign(reference=name) if scored else pd.DataFrame()
    return out


def write_tables(derived: Path, result: dict) -> None:
    """``reference_curves`` and ``gait_scores`` of one reference, each one file
    (tables/<table>/<reference>.parquet, written atomically), then the catalog."""
    for table, df in zip(TABLES, (result["curves"], result["scores"])):
        path = store.table_dir(derived, table) / f"{store.safe_name(result['name'])}.parquet"
        if df.empty:
            path.unlink(missing_ok=True)
        else:
            store.write_parquet(path, schema.to_arrow(table, df))
    catalog.build(derived)


def remember(out: Path, result: dict | None) -> None:
    """The reference a report folder's pages were drawn against (``OUT/reference.json``), for
    the pages written into it later (a comparison rewrites the index)."""
    store.write_json(Path(out) / "reference.json", {"reference": result and not result["note"] and result["name"],
                                                    "where": result and result["where"]})


def remembered(out: Path) -> str | None:
    """The reference ``remember`` recorded for the report folder (None: none)."""
    return (store.read_json(Path(out) / "reference.json") or {}).get("reference") or None
