"""The clinical part of a capture's page: the summary block, the kinematic grid (3 planes x
pelvis, hip, knee, ankle, foot progression), the kinetic grid (moments in the clinical sign
convention, powers) and the Movement Analysis Profile, over the gait cycle, left red and right
green, a reference group's band behind (pipeline/report/scores.py).
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.core import gait_scores
from pipeline.core.inverse_dynamics import MOMENT_SIGNS
from pipeline.report import figures
from pipeline.report.markup import esc

PCT = np.arange(101)
# rows of the grid: (row name, [sagittal, frontal, transverse]): (joint, dof, title, what + and - are)
KINEMATICS = (
    ("pelvis", [("pelvis", "tilt", "Pelvic tilt", "Ant (+) / Post (−)"),
                ("pelvis", "obliquity", "Pelvic obliquity", "left up (+)"),
                ("pelvis", "rotation", "Pelvic rotation", "to the left (+)")]),
    ("hip", [("hip_{s}", "flexion", "Hip flexion", "Flex (+) / Ext (−)"),
             ("hip_{s}", "adduction", "Hip adduction", "Add (+) / Abd (−)"),
             ("hip_{s}", "internal_rotation", "Hip rotation", "Int (+) / Ext (−)")]),
    ("knee", [("knee_{s}", "flexion", "Knee flexion", "Flex (+) / Ext (−)"), None, None]),
    ("ankle", [("ankle_{s}", "dorsiflexion", "Ankle dorsiflexion", "Dor (+) / Pla (−)"),
               ("ankle_{s}", "inversion", "Ankle inversion", "Inv (+) / Eve (−)"), None]),
    ("foot", [None, None, ("foot_{s}", "progression", "Foot progression", "Int (+) / Ext (−)")]),
)
# (joint, dof, title, what + is): internal moments, extensor and plantarflexor up
KINETICS = (("hip_{s}", "flexion", "Hip", "Ext (+) / Flex (−)"), ("knee_{s}", "flexion", "Knee", "Ext (+) / Flex (−)"),
            ("ankle_{s}", "dorsiflexion", "Ankle", "Pla (+) / Dor (−)"))


def curves_by_cycle(con, ids, joint: str, dof: str, quantity: str, variant: str = "as_measured") -> pd.DataFrame:
    """One row per cycle of the captures: capture_id, subject_id, side, cycle and the curve at
    0, 1, ..., 100 % (columns 0 ... 100), ``quantity`` "angle": the joint's angle (deg,
    ``cycle_curves``), "moment": its internal moment in the clinical sign (N m/kg,
    ``MOMENT_SIGNS``), "power": its power (W/kg, + generated); the loads are ``joint_loads`` of
    ``variant`` over each cycle's frames, linearly interpolated in time as cycle_curves is, NaN
    at a point next to a frame whose load is unknown (``complete`` keeps the near-whole ones)."""
    names = [joint.format(s="l"), joint.format(s="r")]
    if quantity == "angle":
        long = con.execute("SELECT k.capture_id, c.subject_id, k.side, k.cycle, k.pct, degrees(k.angle_rad) AS v FROM "
                           "cycle_curves k JOIN captures c USING (capture_id) WHERE k.capture_id IN (SELECT unnest(?)) "
                           "AND k.dof = ? AND k.joint = CASE k.side WHEN 'left' THEN ? ELSE ? END",
                           [list(ids), dof, *names]).df()
        wide = long.pivot_table(index=["capture_id", "subject_id", "side", "cycle"], columns="pct", values="v")
        return wide.reindex(columns=PCT).dropna().reset_index()
    value = (f"{MOMENT_SIGNS.get((joint.format(s='')[:-1], dof), 1.0)!r} * l.torque_nm_per_kg" if quantity == "moment"
             else "l.power_w / s.mass_kg")
    long = con.execute(f"""SELECT g.capture_id, c.subject_id, g.side, g.cycle, g.start_frame, g.end_frame, l.frame,
                          {value} AS v FROM joint_loads l JOIN gait_cycles g ON l.walk_id = g.capture_id
                          AND l.frame BETWEEN g.start_frame AND g.end_frame JOIN captures c ON c.capture_id = g.capture_id
                          LEFT JOIN subjects s ON s.subject_id = c.subject_id WHERE g.capture_id IN (SELECT unnest(?))
                          AND l.variant = ? AND l.known AND l.dof = ? AND l.joint = CASE g.side WHEN 'left' THEN ? ELSE ? END
                          ORDER BY l.frame""", [list(ids), variant, dof, *names]).df()
    rows = []
    for key, g in long.groupby(["capture_id", "subject_id", "side", "cycle"], sort=True, dropna=False):
        s, e = g.start_frame.iloc[0], g.end_frame.iloc[0]
        # every frame of the cycle, NaN where its load is unknown: a point next to one is NaN
        v = g.set_index("frame").v.reindex(np.arange(s, e + 1)).to_numpy()
        rows.append((*key, *np.interp(s + PCT / 100 * (e - s), np.arange(s, e + 1), v)))
    return pd.DataFrame(rows, columns=["capture_id", "subject_id", "side", "cycle", *PCT])


MIN_KNOWN = 0.9      # of a cycle's points, for its peak and its SPM test


def complete(df: pd.DataFrame, min_known: float = MIN_KNOWN) -> pd.DataFrame:
    """The ``curves_by_cycle`` rows with at least ``min_known`` of their points known, their
    gaps (a load unknown at a strike off the plates) filled linearly."""
    v = df[PCT]
    keep = v.notna().mean(axis=1) >= min_known
    filled = v[keep].T.interpolate(limit_direction="both").T
    return pd.concat([df.loc[keep, df.columns.difference(PCT, sort=False)], filled], axis=1)


def side_means(df: pd.DataFrame) -> dict:
    """side -> (mean (101,), SD (101,)) over the cycles of ``curves_by_cycle`` rows, at each point
    over the cycles known there (SD 0 with one)."""
    out = {}
    for side in ("left", "right"):
        d = df[df.side == side][PCT]
        if len(d):
            out[side] = (d.mean().to_numpy(), d.std(ddof=1).fillna(0.0).to_numpy())
    return out


def foot_offs(con, ids) -> dict:
    """side -> the captures' mean foot off, % of the cycle (gait_cycles.stance_pct)."""
    d = con.execute("SELECT side, avg(stance_pct) AS pct FROM gait_cycles WHERE capture_id IN (SELECT unnest(?)) "
                    "GROUP BY side", [list(ids)]).df()
    return dict(zip(d.side, d.pct))


def _side_curves(df: pd.DataFrame) -> list:
    return [(side, PCT, m, sd, figures.SIDE_COLOUR[side], "-") for side, (m, sd) in side_means(df).items()]


def _reference_of(ref: dict | None, joint: str, dof: str):
    if not ref or ref["curves"].empty:
        return None
    name = gait_scores.NAME.get((joint.format(s="l"), dof))
    c = ref["curves"][ref["curves"].variable == name]
    return None if c.empty else (c.pct.to_numpy(), c.mean_deg.to_numpy(), np.nan_to_num(c.sd_deg.to_numpy()))


def _foot_off_lines(offs: dict, ref: dict | None) -> list:
    lines = [(pct, figures.SIDE_COLOUR[side], "--") for side, pct in offs.items() if pct == pct]
    if ref and ref.get("foot_off_pct") is not None:
        lines.append((ref["foot_off_pct"], "#616161", ":"))
    return lines


def legend(ref: dict | None) -> str:
    entries = [("left", figures.LEFT, "-"), ("right", figures.RIGHT, "-"), ("foot off (each side)", "#616161", "--")]
    if ref and not ref["curves"].empty:
        entries += [(f"reference {ref['name']} ± 1 SD", figures.REFERENCE, "band"), ("reference foot off", "#616161", ":")]
    return f"<div class='legend'>{figures.legend_strip(entries)}</div>"


def kinematics_grid(con, ids, offs: dict, ref: dict | None = None) -> str:
    """The kinematic grid: rows pelvis ... foot progression, columns sagittal, frontal,
    transverse; an empty cell where the digital human has no such DOF; ``offs``: ``foot_offs``."""
    offs = _foot_off_lines(offs, ref)
    cells = []
    for _, row in KINEMATICS:
        for spec in row:
            if spec is None:
                cells.append("<div class='cell empty'></div>")
                continue
            joint, dof, title, sign = spec
            curves = _side_curves(curves_by_cycle(con, ids, joint, dof, "angle"))
            cells.append("<div class='cell'>" + (figures.cycle_panel(curves, title, f"{sign}, deg",
                                                                      _reference_of(ref, joint, dof), offs)
                                                 if curves else f"<p>{esc(title)}: no cycles</p>") + "</div>")
    head = "".join(f"<div class='colhead'>{p}</div>" for p in ("Sagittal", "Frontal", "Transverse"))
    return f"<div class='grid3'>{head}{''.join(cells)}</div>"


def kinetics_grid(con, ids, offs: dict, variant: str = "as_measured") -> str:
    """The kinetic grid: hip, knee, ankle rows; internal moment (clinical sign) and power columns;
    ``offs``: ``foot_offs``."""
    offs = _foot_off_lines(offs, None)
    cells = []
    for joint, dof, title, sign in KINETICS:
        for quantity, unit, what in (("moment", "N m/kg", sign), ("power", "W/kg", "Gen (+) / Abs (−)")):
            curves = _side_curves(curves_by_cycle(con, ids, joint, dof, quantity, variant))
            cells.append("<div class='cell'>" + (figures.cycle_panel(curves, f"{title} {quantity}", f"{what}, {unit}",
                                                                      None, offs)
                                                 if curves else f"<p>{title} {quantity}: no cycles with loads</p>")
                         + "</div>")
    head = "".join(f"<div class='colhead'>{p}</div>" for p in ("Moment (internal)", "Power"))
    return f"<div class='grid2'>{head}{''.join(cells)}</div>"


def capture_scores(cid: str, ref: dict | None) -> pd.DataFrame:
    """The capture's ``gait_scores`` rows in a reference's scores.compute result (empty where none)."""
    if not ref or ref["scores"].empty:
        return pd.DataFrame(columns=["side", "variable", "score_deg", "cycles", "variables"])
    return ref["scores"][ref["scores"].capture_id == cid]


def profile(cid: str, ref: dict | None) -> str:
    """The Movement Analysis Profile: every GVS and the GPS, left and right, as bars."""
    s = capture_scores(cid, ref)
    if s.empty:
        return ""
    names = [n for n, _, _ in gait_scores.VARIABLES] + ["GPS"]
    get = lambda side: [s[(s.side == side) & (s.variable == n)].score_deg.sum(min_count=1) for n in names]  # noqa: E731
    return figures.profile_bars(names, get("left"), get("right"),
                                f"Movement Analysis Profile against {ref['name']} (GVS and GPS, deg)")


def summary_block(con, cid: str, ref: dict | None, status: str) -> str:
    """The block at the top of a capture's page: who, how fast, the GPS, the quality verdict."""
    r = con.execute("""SELECT c.subject_id, s.mass_kg, s.height_m, avg(g.speed_m_s) AS speed, avg(g.cadence_steps_min)
                       AS cadence, count(g.cycle) AS cycles FROM captures c LEFT JOIN subjects s USING (subject_id)
                       LEFT JOIN gait_cycles g ON g.capture_id = c.capture_id WHERE c.capture_id = ? GROUP BY ALL""",
                    [cid]).df()
    r = r.iloc[0] if len(r) else pd.Series(dtype=object)
    fmt = lambda v, f: "" if v is None or v != v else format(v, f)  # noqa: E731
    gps = "no reference (gaitware report --reference NAME)"
    if ref and ref.get("note"):
        gps = ref["note"]
    elif ref:
        s = capture_scores(cid, ref).set_index(["side", "variable"])
        if ("overall", "GPS") in s.index:
            gps = (f"{s.loc[('overall', 'GPS'), 'score_deg']:.1f}° overall (left "
                   f"{fmt(s.score_deg.get(('left', 'GPS')), '.1f')}°, right {fmt(s.score_deg.get(('right', 'GPS')), '.1f')}°)"
                   f" against {esc(ref['name'])}")
        else:
            gps = f"not scored against {esc(ref['name'])} (no cycle of Baker's variables)"
    items = [("subject", esc(r.get("subject_id", ""))), ("mass", f"{fmt(r.get('mass_kg'), '.1f')} kg"),
             ("height", f"{fmt(r.get('height_m'), '.2f')} m"), ("speed", f"{fmt(r.get('speed'), '.2f')} m/s"),
             ("cadence", f"{fmt(r.get('cadence'), '.0f')} steps/min"), ("cycles", esc(r.get("cycles", 0))),
             ("GPS", gps), ("quality", f"<span class='{'ok' if status == 'ok' else 'fail'}'>{esc(status)}</span>")]
    return ("<div class='summary' data-summary='capture'>"
            + "".join(f"<div><b>{k}</b> <span data-field='{k}'>{v}</span></div>" for k, v in items) + "</div>")
