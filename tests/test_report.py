"""The HTML reports of the sample (pipeline/report/): every page builds, every link resolves,
every figure has content, and the numbers shown equal SQL on the same tables."""
import re

import numpy as np
import pytest

from pipeline import report, store
from pipeline.store import catalog


@pytest.fixture(scope="module")
def reports(sample_db, tmp_path_factory):
    derived, _ = sample_db
    out = tmp_path_factory.mktemp("reports")
    counts = report.build(derived, out)
    return derived, out, counts


def _row(text: str, key: str) -> list[str]:
    m = re.search(r'<tr data-row="' + re.escape(key) + r'">(.*?)</tr>', text)
    assert m, key
    return [re.sub("<.*?>", "", c) for c in re.findall(r"<td[^>]*>(.*?)</td>", m.group(1))]


def test_every_page_builds_and_every_link_resolves(reports):
    derived, out, counts = reports
    pages = sorted(out.rglob("*.html"))
    assert counts["captures"] >= 1 and counts["walks"] >= 4
    assert len(pages) == 1 + counts["captures"] + counts["walks"]
    for p in pages:
        text = p.read_text()
        # nothing to fetch: no scripts, styles or images from elsewhere (xmlns URIs are names, not
        # loads; a simulation's PNG strip is inline, a data: URI)
        assert not re.search(r"<link|<iframe|src=(?!'data:image/png;base64,)|@import|url\((?!#)|fetch\(|XMLHttpRequest",
                             text), p
        # one inline script: the tables' sorting (report.SORT_JS)
        assert re.findall(r"<script>(.*?)</script>", text, re.S) == [report.SORT_JS], p
        for href in re.findall(r"href=['\"]([^'\"]+)['\"]", text):
            if href.startswith("#"):            # an SVG's own marker or clip path
                assert f'id="{href[1:]}"' in text, (p, href)
            else:
                assert not href.startswith(("http:", "https:", "//")) and (p.parent / href).resolve().exists(), (p, href)
        if p.name != "index.html":
            svgs = re.findall(r"<svg.*?</svg>", text, flags=re.S)
            assert svgs and all(s.count("<path") >= 3 for s in svgs), p       # axes, and data drawn


def test_the_numbers_shown_are_the_databases(reports):
    derived, out, _ = reports
    con = catalog.connect(derived)
    index = (out / "index.html").read_text()
    for w in con.execute("SELECT walk_id, variant, final_mean_mm, iterations FROM walks").df().itertuples():
        cells = _row(index, f"walks:{w.walk_id}|{w.variant}")
        assert report.cell(round(w.final_mean_mm, 3)) in cells and str(w.iterations) in cells, (w, cells)
    cid = con.execute("SELECT capture_id FROM kinematics_quality LIMIT 1").fetchone()[0]
    rms = con.execute("SELECT round(1000 * rms_m, 2) FROM kinematics_quality WHERE capture_id = ? AND marker = 'all'",
                      [cid]).fetchone()[0]
    page = (out / report.capture_name(cid)).read_text()
    assert _row(page, ":all")[1] == report.cell(rms)
    assert _row(index, f"quality:{cid}")[1] == report.cell(rms)
    # the convergence table of a walk page is its stabilization log
    w = con.execute("SELECT walk_id, variant FROM walks WHERE body_kind = 'capture' LIMIT 1").fetchone()
    log = con.execute("SELECT iteration, round(mean_mm, 3) FROM stabilization WHERE walk_id = ? AND variant = ?",
                      list(w)).fetchall()
    page = (out / report.walk_name(*w)).read_text()
    for it, mean in log:
        assert _row(page, f":{it}")[1] == report.cell(mean)


def _frame_peaks(con, cycles, ids, variant: str) -> np.ndarray:
    """Each cycle's largest internal knee extensor moment (N m/kg, the clinical sign: minus our
    knee flexion torque) over its frames, from joint_loads and gait_cycles by pandas (not the
    page's interpolated curves): cycles with 90 % of their frames known."""
    loads = con.execute("SELECT walk_id, joint, frame, torque_nm_per_kg FROM joint_loads WHERE variant = ? AND known "
                        "AND dof = 'flexion' AND joint IN ('knee_l', 'knee_r')", [variant]).df()
    peaks = []
    for c in cycles[cycles.capture_id.isin(ids)].itertuples():
        joint = "knee_l" if c.side == "left" else "knee_r"
        m = loads[(loads.walk_id == c.capture_id) & (loads.joint == joint) & loads.frame.between(c.start_frame, c.end_frame)]
        if len(m) >= 0.9 * (c.end_frame - c.start_frame + 1):
            peaks.append(float((-m.torque_nm_per_kg).max()))
    return np.array(peaks)


def test_compare_with_and_without_a_bag(reports):
    derived, out, _ = reports
    # the sample's walk is implausible (its ankle sits on the model's 35 deg dorsiflexion for 30 %
    # of the walk, where Vicon's angle reaches 45): a comparison leaves it out unless asked
    with pytest.raises(ValueError, match="every capture it selects is implausible.*--include-implausible"):
        report.compare(derived, out, "variant=as_measured", "variant=load_back_10kg")
    path = report.compare(derived, out, "variant=as_measured", "variant=load_back_10kg", include_implausible=True)
    text = path.read_text()
    assert f"href='compare/{path.name}'" in (out / "index.html").read_text()     # the index links it
    assert text.count("<svg") >= 7      # the legend, six curves and, with spm1d, the tests
    con = catalog.connect(derived)
    ids = con.execute("SELECT DISTINCT capture_id FROM kinematics_quality").df().capture_id.tolist()
    cycles = con.execute("SELECT capture_id, side, start_frame, end_frame FROM gait_cycles").df()
    head = re.findall(r"<th>(.*?)</th>", text)
    col = {name: head.index(name) for name in ("n_a", "mean_a", "mean_b", "B - A", "95% CI low", "95% CI high")}
    speed = con.execute("SELECT avg(speed_m_s), count(*) FROM gait_cycles").fetchone()
    row = _row(text, "diff:speed")
    assert row[col["mean_a"]] == report.cell(speed[0]) == row[col["mean_b"]] and row[col["n_a"]] == str(speed[1])
    # the same cycles with and without a bag: paired by cycle, the page says so
    assert "paired by gait cycle" in text and _row(text, "diff:speed")[col["n_a"]] == _row(text, "diff:speed")[
        head.index("n_b")]
    # the angles are the measured walk's whatever the loads' variant: B - A is 0 (and the page says why)
    assert "the variant (as_measured, load_back_10kg) changes the loads" in text
    knee = con.execute("SELECT avg(m) FROM (SELECT max(degrees(angle_rad)) AS m FROM cycle_curves WHERE joint = "
                       "'knee_' || left(side, 1) AND dof = 'flexion' GROUP BY capture_id, side, cycle)").fetchone()[0]
    row = _row(text, "diff:peak knee flexion")
    assert row[col["mean_a"]] == report.cell(knee) and row[col["B - A"]] == report.cell(0.0)
    for variant, key in (("as_measured", "mean_a"), ("load_back_10kg", "mean_b")):
        peaks = _frame_peaks(con, cycles, ids, variant)
        shown = float(_row(text, "diff:peak knee extensor moment")[col[key]])
        # the page's curve is interpolated at 101 points: its peak is the frames' to within 3 %
        assert len(peaks) and shown == pytest.approx(peaks.mean(), rel=0.03), (variant, shown, peaks)
    # paired, the interval is narrower than Welch's on the same n and SDs (the cycles with and
    # without the bag move together)
    from scipy import stats
    row = _row(text, "diff:peak knee extensor moment")
    n, sd_a, sd_b = int(row[col["n_a"]]), float(row[head.index("sd_a")]), float(row[head.index("sd_b")])
    lo, hi = float(row[col["95% CI low"]]), float(row[col["95% CI high"]])
    va, vb = sd_a ** 2 / n, sd_b ** 2 / n
    welch = stats.t.ppf(0.975, (va + vb) ** 2 / (va ** 2 / (n - 1) + vb ** 2 / (n - 1))) * np.sqrt(va + vb)
    assert n >= 2 and (hi - lo) / 2 < 0.5 * welch, (lo, hi, welch)
    with pytest.raises(ValueError, match="give subject"):
        report.compare(derived, out, "session=x", "variant=as_measured")


def _chromium():
    import shutil
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if not exe:
        pytest.skip("headless Chromium not installed (Debian: apt-get install chromium; .ci/run does)")
    return exe


def test_pages_render_in_headless_chromium(reports, tmp_path):
    import subprocess

    from PIL import Image
    exe = _chromium()
    derived, out, _ = reports
    cid = catalog.connect(derived).execute("SELECT capture_id FROM kinematics_quality LIMIT 1").fetchone()[0]
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run"]
    for page, height in ((out / "index.html", 1400), (out / report.capture_name(cid), 2400)):
        dom = subprocess.run([exe, *flags, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=60).stdout
        assert dom.count("<svg") == page.read_text().count("<svg") and "<table" in dom, page
        shot = tmp_path / f"{page.stem}.png"
        subprocess.run([exe, *flags, f"--window-size=1200,{height}", f"--screenshot={shot}", page.as_uri()],
                       capture_output=True, timeout=60)
        img = np.asarray(Image.open(shot).convert("L"))
        assert img.shape[0] == height and (img < 200).mean() > 0.02, page      # drawn, not a blank page


def test_compare_a_human_walk_with_its_h7_retarget(reports):
    derived, out, _ = reports
    con = catalog.connect(derived)
    wid = con.execute("SELECT walk_id FROM retarget_quality ORDER BY walk_id LIMIT 1").fetchone()[0]
    a, b = f"walk={wid}", f"walk={wid},variant=h7"
    text = report.compare(derived, out, a, b).read_text()
    assert text.count("<svg") == 3
    head = re.findall(r"<th>(.*?)</th>", text)
    col = head.index("peak knee, deg")
    human = con.execute("SELECT max(degrees(angle_rad)) FROM joint_angles WHERE walk_id = ? AND variant = 'stabilized' "
                        "AND joint = 'knee_l' AND dof = 'flexion'", [wid]).fetchone()[0]
    robot = con.execute("SELECT max(degrees(angle_rad)) FROM robot_trajectories WHERE walk_id = ? AND variant = 'h7' AND "
                        "joint = 'knee_l_pitch'", [wid]).fetchone()[0]
    assert _row(text, f":{a}")[col] == report.cell(human) and _row(text, f":{b}")[col] == report.cell(robot)
    with pytest.raises(ValueError, match="a walk compares with a walk"):
        report.compare(derived, out, a, "variant=as_measured")


def test_a_run_without_strips_or_before_leaves_them_to_the_report(sample_db, tmp_path):
    """`simulate` without --strips renders none and says so in strip_note; the report renders
    the strip of each walk page it writes, and it is the one the run renders with --strips, byte
    for byte (the replay is deterministic). Without --before (issue 27) the run stores no
    "before" replay; each walk page replays it and shows the row the --before run stored."""
    import base64
    import shutil

    from pipeline.stages import simulate
    derived, _ = sample_db
    work = tmp_path / "derived"
    shutil.copytree(derived, work)
    assert simulate.run(work, simulate.SimulateOptions())["failed"] == 0
    con = catalog.connect(work)
    sims = con.execute("SELECT walk_id, variant, trajectory, strip_png, strip_note FROM simulation").df()
    con.close()
    assert len(sims) >= 3 and (sims.trajectory == "after").all()
    assert sims.strip_png.isna().all() and (sims.strip_note == simulate.NOT_RENDERED).all()
    con = catalog.connect(derived)
    stored = con.execute("SELECT walk_id, variant, cop_rms_mm, fell FROM simulation WHERE trajectory = 'before'").df()
    con.close()
    assert len(stored) >= 3
    out = tmp_path / "reports"
    report.build(work, out)
    for r in stored.itertuples():
        cells = _row((out / report.walk_name(r.walk_id, r.variant)).read_text(), ":before")
        assert report.cell(round(r.cop_rms_mm, 3)) in cells and report.cell(r.fell) in cells, (r, cells)
    if simulate.GL_BACKEND is None:
        pytest.skip("no OpenGL for offscreen rendering here (no display, OSMesa or EGL; Debian: libosmesa6)")
    for r in sims.itertuples():
        page = (out / report.walk_name(r.walk_id, r.variant)).read_text()
        rendered = (derived / "simulation" / f"{store.safe_name(r.walk_id + '.' + r.variant)}.png").read_bytes()
        assert f"data:image/png;base64,{base64.b64encode(rendered).decode()}'" in page, r.walk_id


def test_walk_pages_show_the_simulation_and_the_index_lists_the_walks_that_fell(reports):
    derived, out, _ = reports
    con = catalog.connect(derived)
    index = (out / "index.html").read_text()
    fell = con.execute("SELECT walk_id, variant FROM simulation WHERE fell AND trajectory = 'after'").fetchall()
    shown = re.findall(r'data-row="fell:([^"|]*)\|([^"]*)"', index)
    assert sorted(shown) == sorted(fell)
    sims = con.execute("SELECT walk_id, variant, trajectory, cop_rms_mm, fell, strip_png FROM simulation").df()
    assert len(sims) and len(re.findall(r'data-row="simulation:', index)) == len(sims)
    for r in sims.itertuples():
        text = (out / report.walk_name(r.walk_id, r.variant)).read_text()
        cells = _row(text, f":{r.trajectory}")
        assert report.cell(round(r.cop_rms_mm, 3)) in cells and report.cell(r.fell) in cells, (r, cells)
        assert "simulated CoP x vs the planned ZMP" in text
        assert ("data:image/png;base64," in text) == bool(r.strip_png)


def test_a_report_of_unchanged_tables_is_kept_and_a_change_draws_it_again(sample_db, tmp_path):
    """Issue 27: a report whose inputs are the same bytes (inputs_key) writes nothing again, a
    table rewritten with the same bytes too (a stage that skips its work rewrites its
    stage_failures so); a table rewritten with other bytes, or a page deleted, draws every page
    again; with a reference, whose tables the build writes, the next build is kept."""
    import shutil

    import pyarrow.parquet as pq
    derived, _ = sample_db
    work, out = tmp_path / "derived", tmp_path / "reports"
    shutil.copytree(derived, work)
    first = report.build(work, out)
    assert not first["skipped"] and first["walks"] >= 3
    drawn = {p: p.stat().st_mtime_ns for p in out.rglob("*.html")}
    again = report.build(work, out)
    assert again["skipped"] and (again["captures"], again["walks"]) == (first["captures"], first["walks"])
    assert again["capture_pages"] == first["capture_pages"]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.html")} == drawn
    table = next((work / "tables" / "walks").rglob("*.parquet"))
    store.write_bytes(table, table.read_bytes())                            # a new file, the same bytes
    assert report.build(work, out)["skipped"]
    pq.write_table(pq.read_table(table), table, compression="gzip")      # the same rows, other bytes
    assert not report.build(work, out)["skipped"]
    page = first["capture_pages"][0]
    page.unlink()
    assert not report.build(work, out)["skipped"] and page.exists()
    assert report.build(work, out)["skipped"]
    assert not report.build(work, out, "everyone")["skipped"] and report.build(work, out, "everyone")["skipped"]


def test_two_workers_draw_the_pages_one_draws(reports, tmp_path):
    """Issue 27: the pages drawn over two worker processes, a few pages a unit, are byte for byte
    the pages this process draws alone from the same tables (all drawn here: other tests of this
    module add variants to the sample's DERIVED after the module's report): by `gaitware report
    -j 2`, whose workers are forked, and by this process over two workers, which start from a
    forkserver where this process has rendered a strip (the session's sample did, with OpenGL
    here). Every capture and walk page, none missing, none more."""
    import subprocess
    import sys

    from pipeline.stages import parallel
    derived, _, _ = reports
    one = report.build(derived, tmp_path / "one")
    with parallel.settings(2):
        two = report.build(derived, tmp_path / "two")
    assert (two["captures"], two["walks"]) == (one["captures"], one["walks"])
    done = subprocess.run([sys.executable, "-m", "pipeline", "report", "--derived", str(derived), "--out",
                           str(tmp_path / "cli"), "-j", "2"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]          # a hung worker fails at the timeout

    def pages(root):
        return {p.relative_to(root): p.read_bytes() for p in root.rglob("*.html") if p.name != "index.html"}
    assert len(pages(tmp_path / "two")) == one["captures"] + one["walks"]
    assert pages(tmp_path / "two") == pages(tmp_path / "one")
    assert pages(tmp_path / "cli") == pages(tmp_path / "one")
