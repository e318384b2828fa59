"""Issue 24: capture pages as a gait lab hands them out, against a reference group from the
database: the shared Plug-in Gait captures laid out as labs keep them (conftest's ``lab``)."""
import re
import shutil
import subprocess

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline import report
from pipeline.core import gait_scores
from pipeline.report import clinical, figures, scores
from pipeline.store import catalog, quality, schema


@pytest.fixture(scope="module")
def scored(lab, tmp_path_factory):
    """The lab's DERIVED (a copy) reported against the reference of everyone in it."""
    _, derived, _ = lab
    root = tmp_path_factory.mktemp("scored")
    work, out = root / "derived", root / "reports"
    shutil.copytree(derived, work)
    summary = report.build(work, out, "everyone")
    con = catalog.connect(work)
    yield work, out, con, summary
    con.close()


def test_the_scores_in_the_table_are_the_sql_of_their_definition(scored):
    """A GVS in gait_scores equals the RMS, by SQL over cycle_curves and reference_curves, of the
    capture's cycles off the reference mean at 0, 2, ..., 100 %; the reference mean equals the
    mean over subjects of each subject's mean (by SQL); the overall GPS is the RMS of the GVS."""
    work, _, con, summary = scored
    assert summary["reference_note"] is None
    for table in ("reference_curves", "gait_scores"):
        f = work / "tables" / table / "everyone.parquet"
        assert pq.read_schema(f).remove_metadata().equals(schema.arrow_schema(table)), f
    subjects = con.execute("SELECT max(subjects) FROM reference_curves WHERE reference = 'everyone'").fetchone()[0]
    assert subjects >= gait_scores.MIN_SUBJECTS
    gvs = con.execute("SELECT capture_id, score_deg FROM gait_scores WHERE reference = 'everyone' AND side = 'left' "
                      "AND variable = 'knee flexion' ORDER BY capture_id").df()
    assert len(gvs) >= 3
    for cid, score in gvs.itertuples(index=False):
        sql = con.execute("SELECT sqrt(avg((degrees(k.angle_rad) - r.mean_deg) ^ 2)) FROM cycle_curves k JOIN "
                          "reference_curves r ON r.reference = 'everyone' AND r.variable = 'knee flexion' AND r.pct = "
                          "k.pct WHERE k.capture_id = ? AND k.side = 'left' AND k.joint = 'knee_l' AND k.dof = 'flexion'",
                          [cid]).fetchone()[0]
        assert score == pytest.approx(sql, abs=1e-9), cid
    mean = con.execute("""SELECT avg(m) FROM (SELECT c.subject_id, avg(degrees(k.angle_rad)) AS m FROM cycle_curves k
                          JOIN captures c USING (capture_id) WHERE k.capture_id IN (SELECT unnest(?))
                          AND k.joint = 'knee_' || left(k.side, 1) AND k.dof = 'flexion' AND k.pct = 50 GROUP BY 1)""",
                       [list(scores.members(con, "true").capture_id)]).fetchone()[0]
    ref = con.execute("SELECT mean_deg FROM reference_curves WHERE reference = 'everyone' AND variable = 'knee flexion' "
                      "AND pct = 50").fetchone()[0]
    assert ref == pytest.approx(mean, abs=1e-9)
    s = con.execute("SELECT capture_id, side, variable, score_deg, variables FROM gait_scores WHERE reference = "
                    "'everyone'").df()
    for cid, g in s.groupby("capture_id"):
        gps = g[(g.side == "overall") & (g.variable == "GPS")]
        gvs = g[g.variable != "GPS"]
        assert len(gps) == 1 and gps.variables.item() == len(gvs), cid
        assert gps.score_deg.item() == pytest.approx(np.sqrt(np.mean(gvs.score_deg ** 2)), abs=1e-9)
    # measured: every capture of the lab has all fifteen; a GPS of normal walking is a few degrees
    assert (s[s.variable == "GPS"].query("side == 'overall'").variables == 15).all()
    assert s[(s.variable == "GPS") & (s.side == "overall")].score_deg.median() < 12.0


def test_implausible_captures_stay_out_of_a_reference_and_few_subjects_make_none(scored):
    _, _, con, _ = scored
    bad = set(quality.summary(con).query("status != 'ok'").capture_id)
    members = scores.members(con, "true")
    assert bad and not bad & set(members.capture_id)
    walked = set(con.execute("SELECT DISTINCT capture_id FROM cycle_curves").df().capture_id)
    assert bad & walked and bad & walked <= set(con.execute("SELECT capture_id FROM gait_scores").df().capture_id)
    one = members.subject_id.iloc[0]
    small = scores.compute(con, f"c.subject_id = '{one}'")
    assert small["curves"].empty and small["scores"].empty
    assert "has 1 subject(s)" in small["note"] and "at least 3" in small["note"]
    with pytest.raises(ValueError, match="no schema/references/nobody.toml"):
        scores.resolve("nobody")
    with pytest.raises(ValueError, match="does not run over captures c and subjects s"):
        scores.members(con, "s.no_such_column > 1")


def test_a_capture_page_has_the_summary_the_grids_the_band_and_the_foot_off_lines(scored):
    """The summary block (GPS as in gait_scores), the kinematic grid of 3 planes x 5 rows
    (ten panels, the DOFs the digital human has; five cells empty), the kinetic grid (moments
    and powers, in the clinical signs), left red and right green, the reference's grey band,
    each side's foot off as a dashed line in its colour, the MAP."""
    work, out, con, _ = scored
    cid = con.execute("SELECT capture_id FROM gait_scores WHERE variable = 'GPS' ORDER BY capture_id LIMIT 1").fetchone()[0]
    text = (out / report.capture_name(cid)).read_text()
    gps = con.execute("SELECT score_deg FROM gait_scores WHERE capture_id = ? AND side = 'overall' AND variable = 'GPS'",
                      [cid]).fetchone()[0]
    block = re.search(r"<div class='summary' data-summary='capture'>(.*?)</div></div>", text, re.S).group(1)
    assert f"{gps:.1f}° overall" in block and "against everyone" in block and "kg" in block
    grid = re.search(r"<div class='grid3'>(.*?)</div></div>(?=<svg|<h2)", text, re.S).group(0)
    assert grid.count("<svg") == 10 and grid.count("class='cell empty'") == 5
    for title in ("Pelvic tilt", "Hip rotation", "Knee flexion", "Ankle inversion", "Foot progression"):
        assert f">{title}<" in grid
    assert text.count("class='grid2'") == 1
    assert f"stroke: {figures.LEFT}" in grid and f"stroke: {figures.RIGHT}" in grid and f"fill: {figures.REFERENCE}" in grid
    assert "Movement Analysis Profile against everyone" in text
    # each kinematic panel carries two dashed foot-off lines, one in each side's colour
    for colour in (figures.LEFT, figures.RIGHT):
        dashed = re.findall(r"stroke-dasharray: [^;]+; stroke-dashoffset: [^;]+; stroke: " + colour, grid)
        assert len(dashed) >= 10, (colour, len(dashed))
    # the moments in the clinical sign: the internal plantarflexor moment of late stance is up.
    # Measured on the lab's captures: peaks of 0.5-1.7 N m/kg at 42-53 % of the cycle, troughs
    # above -0.2
    peaks = []
    for c in con.execute("SELECT DISTINCT capture_id FROM gait_scores").df().capture_id:
        ankle = clinical.side_means(clinical.curves_by_cycle(con, [c], "ankle_{s}", "dorsiflexion", "moment"))
        peaks += [(np.nanmax(m), np.nanmin(m), int(np.nanargmax(m))) for m, _ in ankle.values()]
    top, low, at = np.array(peaks).T
    assert len(peaks) >= 10 and np.median(top) > 1.0 and (top > 5 * np.abs(low)).mean() > 0.8
    assert ((at >= 35) & (at <= 60)).mean() > 0.75, at
    # and the ankle's power generated at push-off is up: measured peaks of 2.6-4.5 W/kg at 50-57 %
    # of the cycle on most sides (0.6-1.1 where a foot was partly off its plate)
    bursts = []
    for c in con.execute("SELECT DISTINCT capture_id FROM gait_scores").df().capture_id:
        power = clinical.side_means(clinical.curves_by_cycle(con, [c], "ankle_{s}", "dorsiflexion", "power"))
        bursts += [(np.nanmax(m), np.nanmin(m), int(np.nanargmax(m))) for m, _ in power.values()]
    top, low, at = np.array(bursts).T
    assert np.median(top) > 2.0 and (top > 2 * np.abs(low)).mean() > 0.8 and ((at >= 45) & (at <= 62)).mean() > 0.8


def test_the_page_renders_with_its_grid_in_headless_chromium(scored, tmp_path):
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        pytest.skip("headless Chromium not installed (Debian: apt-get install chromium; .ci/run does)")
    work, out, con, _ = scored
    cid = con.execute("SELECT capture_id FROM gait_scores ORDER BY capture_id LIMIT 1").fetchone()[0]
    page = out / report.capture_name(cid)
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run"]
    dom = subprocess.run([exe, *flags, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=60).stdout
    assert "data-summary=\"capture\"" in dom and dom.count("<svg") == page.read_text().count("<svg")
    # drawn: the grid's part of the page, as Chromium paints it, is not blank
    from PIL import Image
    shot = tmp_path / "page.png"
    subprocess.run([exe, *flags, "--window-size=1200,2400", f"--screenshot={shot}", page.as_uri()], capture_output=True,
                   timeout=60)
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    red = (np.abs(img - (0xd6, 0x27, 0x28)).sum(axis=2) < 60).mean()
    green = (np.abs(img - (0x2c, 0xa0, 0x2c)).sum(axis=2) < 60).mean()
    assert img.shape[0] == 2400 and (img.sum(axis=2) < 600).mean() > 0.02 and red > 1e-4 and green > 1e-4
    # the index opened as index.html#sort=gps_deg: its captures sorted by their GPS, lowest first
    index = (out / "index.html").resolve().as_uri() + "#sort=gps_deg"
    dom = subprocess.run([exe, *flags, "--virtual-time-budget=2000", "--dump-dom", index], capture_output=True, text=True,
                         timeout=60).stdout
    rows = re.findall(r'<tr data-row=":([^"]+)">(.*?)</tr>', dom.split("<h2>Subjects")[0], re.S)
    gps = con.execute("SELECT capture_id, round(score_deg, 2) FROM gait_scores WHERE side = 'overall' AND "
                      "variable = 'GPS' AND reference = 'everyone' ORDER BY round(score_deg, 2), capture_id").fetchall()
    shown = [r[0] for r in rows if r[0] in {c for c, _ in gps}]
    assert shown == [c for c, _ in gps]
    # printed to A4: a PDF of several pages
    pdf = report.print_pdf(page)
    blob = pdf.read_bytes()
    assert blob.startswith(b"%PDF") and blob.count(b"/Type /Page") - blob.count(b"/Type /Pages") >= 3
