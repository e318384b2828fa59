"""Two selections of captures compared (``gaitware report --compare A B``): their curves over
the gait cycle overlaid, a table of spatiotemporal parameters and peaks with B - A and its 95 %
confidence interval, and an SPM{t} test over the cycle of each curve (pipeline/report/spm.py).

The observations are the selections' gait cycles, both sides pooled (a subject's shoe A
against shoe B), with Welch's interval and a two-sample SPM{t}; where A and B hold the same
subjects, 3 or more (pre and post, with and without a bag), each subject's mean over his
cycles, paired.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.core import statistics
from pipeline.report import clinical, figures, spm
from pipeline.report.markup import esc, table

PCT = clinical.PCT
# (key, joint, dof, quantity, title, unit, what + is)
CURVES = (("hip_angle", "hip_{s}", "flexion", "angle", "Hip flexion", "deg", "Flex (+)"),
          ("knee_angle", "knee_{s}", "flexion", "angle", "Knee flexion", "deg", "Flex (+)"),
          ("ankle_angle", "ankle_{s}", "dorsiflexion", "angle", "Ankle dorsiflexion", "deg", "Dor (+)"),
          ("hip_moment", "hip_{s}", "flexion", "moment", "Hip moment", "N m/kg", "Ext (+)"),
          ("knee_moment", "knee_{s}", "flexion", "moment", "Knee moment", "N m/kg", "Ext (+)"),
          ("ankle_moment", "ankle_{s}", "dorsiflexion", "moment", "Ankle moment", "N m/kg", "Pla (+)"))
PEAKS = {"hip_angle": "peak hip flexion", "knee_angle": "peak knee flexion", "ankle_angle": "peak ankle dorsiflexion",
         "hip_moment": "peak hip extensor moment", "knee_moment": "peak knee extensor moment",
         "ankle_moment": "peak ankle plantarflexor moment"}
SPATIOTEMPORAL = (("speed_m_s", "speed", "m/s"), ("stride_length_m", "stride length", "m"),
                  ("cadence_steps_min", "cadence", "steps/min"), ("stance_pct", "stance", "% of the cycle"))
STYLE = ("-", "--")       # A, B


CYCLE = ["capture_id", "side", "cycle"]


def pairing(sel: list) -> str | None:
    """How A's observations pair with B's: "cycle" where both hold the very same gait cycles (one
    walk's loads with and without a bag), "subject" where both hold the same 3 subjects or more
    (pre and post), else None (two samples)."""
    a, b = (set(map(tuple, s["cycles"][CYCLE].to_numpy())) for s in sel)
    if a and a == b:
        return "cycle"
    a, b = (set(s["cycles"].subject_id) for s in sel)
    return "subject" if a == b and len(a) >= 3 else None


def _observations(frames: list, columns, paired: str | None) -> list:
    """A's and B's rows as observation arrays: each cycle; paired by cycle, the cycles both have in
    one order; paired by subject, each subject's mean over his cycles, of the subjects both have."""
    if paired is None:
        return [f[columns].to_numpy() for f in frames]
    keys = CYCLE if paired == "cycle" else ["subject_id"]
    rows = [f.groupby(keys)[columns].mean() for f in frames]
    both = rows[0].index.intersection(rows[1].index).sort_values()
    return [r.loc[both].to_numpy() for r in rows]


def selection_data(con, ids, variant: str) -> dict:
    """A selection's gait cycles (gait_cycles rows with subject_id) and, per curve of CURVES,
    its cycles' curves (``curves_by_cycle``)."""
    cycles = con.execute("SELECT g.*, c.subject_id FROM gait_cycles g JOIN captures c USING (capture_id) WHERE "
                         "g.capture_id IN (SELECT unnest(?))", [list(ids)]).df()
    return {"cycles": cycles, "curves": {k: clinical.curves_by_cycle(con, ids, j, d, q, variant)
                                         for k, j, d, q, *_ in CURVES}}


def differences(sel: list, paired: str | None) -> pd.DataFrame:
    """The table: per parameter, each selection's n, mean and SD, B - A and its 95 % CI."""
    rows = []
    for col, name, unit in SPATIOTEMPORAL:
        a, b = _observations([s["cycles"] for s in sel], [col], paired)
        rows.append({"parameter": name, "unit": unit, **statistics.difference(a[:, 0], b[:, 0], paired is not None)})
    for key, _, _, _, _, unit, _ in CURVES:
        kept = [clinical.complete(s["curves"][key]) for s in sel]
        a, b = _observations([c.assign(peak=c[PCT].max(axis=1)) for c in kept], ["peak"], paired)
        rows.append({"parameter": PEAKS[key], "unit": unit, **statistics.difference(a[:, 0], b[:, 0], paired is not None)})
    return pd.DataFrame(rows)


def overlay(sel: list, key: str, title: str, ylabel: str) -> str:
    """A and B over the cycle in one panel: A solid, B dashed; left red, right green."""
    curves = []
    for s, style in zip(sel, STYLE):
        for side, (m, sd) in clinical.side_means(s["curves"][key]).items():
            curves.append((f"{s['label']} {side}", PCT, m, sd, figures.SIDE_COLOUR[side], style))
    return figures.cycle_panel(curves, title, ylabel)


def spm_test(sel: list, key: str, paired: str | None) -> dict | None:
    """The SPM{t} of B - A over the cycle of one curve, over the cycles ``clinical.complete``
    keeps; None where a selection has fewer than 2 observations (or, paired, pairs)."""
    a, b = _observations([clinical.complete(s["curves"][key]) for s in sel], list(PCT), paired)
    if len(a) < 2 or len(b) < 2:
        return None
    return spm.ttest(a, b, paired is not None)


def _grid(panels: list) -> str:
    return "<div class='grid3'>" + "".join(f"<div class='cell'>{p}</div>" for p in panels) + "</div>"


def page_body(sel: list, left_out: list) -> str:
    """The comparison page's body: who is compared, the table of differences, the curves, the
    SPM tests."""
    paired = pairing(sel)
    how = {"cycle": "paired by gait cycle (A and B hold the same cycles): paired t interval and SPM{t}",
           "subject": "paired by subject: each subject's mean over his cycles (the same subjects in A and B)",
           None: "each gait cycle an observation, both sides pooled (Welch's interval, two-sample SPM{t})"}[paired]
    variants = {s["variant"] for s in sel}
    if variants != {"as_measured"}:
        how += (". The joint angles, their peaks and the spatiotemporal parameters are the measured walk's "
                f"(cycle_curves, gait_cycles); the variant ({', '.join(sorted(variants))}) changes the loads")
    who = "".join(f"<li><b>{'AB'[i]}</b> ({'solid' if i == 0 else 'dashed'}): {esc(s['label'])}: "
                  f"{len(s['ids'])} captures, {s['cycles'].subject_id.nunique()} subjects, {len(s['cycles'])} cycles"
                  "</li>" for i, s in enumerate(sel))
    note = (f"<p>Left out as implausible or failed (capture_quality; --include-implausible keeps them): "
            f"{esc(', '.join(left_out))}.</p>" if left_out else "")
    diff = differences(sel, paired).rename(columns={"diff": "B - A", "ci_low": "95% CI low", "ci_high": "95% CI high"})
    parts = [f"<ul>{who}</ul>{note}<p>Statistics: {how}; 95 % confidence intervals; SPM at alpha "
             f"{spm.ALPHA}, two-tailed. Peaks and SPM tests take the cycles with {clinical.MIN_KNOWN:.0%} of their "
             "points known at least (a load is unknown where a foot strikes off the plates), their gaps filled "
             "linearly.</p>", "<h2>Differences (B - A)</h2>",
             table(diff.drop(columns=["df"]).round(3), key=["parameter"], name="diff")]
    legend = figures.legend_strip([(f"A {sel[0]['label']}", "#424242", "-"), (f"B {sel[1]['label']}", "#424242", "--"),
                                   ("left", figures.LEFT, "-"), ("right", figures.RIGHT, "-")])
    panels = [overlay(sel, key, title, f"{what}, {unit}") for key, _, _, _, title, unit, what in CURVES]
    parts += ["<h2>Over the gait cycle (mean ± SD)</h2>", f"<div class='legend'>{legend}</div>",
              _grid(panels)]
    if not spm.available():
        return "".join(parts + [f"<h2>SPM{{t}}</h2><p>{esc(spm.MISSING)}.</p>"])
    tests, rows = [], []
    for key, _, _, _, title, _, _ in CURVES:
        try:
            r = spm_test(sel, key, paired)
        except ValueError as e:      # spm1d's data checks (e.g. zero variance: the same cycles in A and in B)
            r, why = None, f"not testable: {str(e).strip().splitlines()[0].rstrip(':')}"
        else:
            why = "too few observations"
        if r is None:
            rows.append({"curve": title, "test": why, "threshold_t": np.nan, "clusters": 0})
            continue
        tests.append(figures.spm_panel(r["t"], r["threshold"], r["clusters"], f"{title}: SPM{{t}} of B - A"))
        span = "; ".join(f"{s:.0f}-{e:.0f} % (p = {p:.3g})" for s, e, p in r["clusters"]) or "none"
        rows.append({"curve": title, "test": r["test"], "threshold_t": r["threshold"], "clusters": len(r["clusters"]),
                     "where (p)": span})
    return "".join(parts + ["<h2>SPM{t} over the cycle (B - A; suprathreshold clusters shaded)</h2>",
                            table(pd.DataFrame(rows).round(3), key=["curve"], name="spm"),
                            _grid(tests)])
