"""The report's figures (pipeline/report/figures.py): drawn once, their margins fitted to their
own labels, so that no text falls off the figure and no panel keeps room it does not use."""
import matplotlib.figure
import numpy as np
import pytest

from pipeline.report import figures

X = np.linspace(0, 100, 101)


def _extents(monkeypatch) -> list:
    """(content's tight bbox, figure size), inches, of every figure saved while patched."""
    seen, save = [], matplotlib.figure.Figure.savefig

    def spy(fig, *args, **kwargs):
        save(fig, *args, **kwargs)
        bbox = fig.get_tightbbox(fig.canvas.get_renderer())
        seen.append(((bbox.x0, bbox.y0, bbox.x1, bbox.y1), (fig.get_figwidth(), fig.get_figheight())))
    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    return seen


@pytest.mark.parametrize("scale, offset", [(1.0, 0.0), (12000.0, -4000.0), (0.001, 0.2501), (40.0, 0.0),
                                           (1e-7, 0.0), (1e-4, 1000.0)])
def test_every_label_is_on_the_figure_and_the_left_margin_is_the_labels(monkeypatch, scale, offset):
    """The y tick labels of 1 to 6 characters (0.2501 ± 0.001 gives 0.25100: seven) and the y
    label fit inside the figure's left edge with at most 0.15 in to spare; the title, the x
    labels and the right end of the x axis inside the others, the title raised over an offset
    text (1e-7 gives '1e−7', 1000 ± 1e-4 '+1e3'). A fixed left margin fails one side or the
    other (0.66 in: the seven-character labels fall off; a tight one wastes room on '0', '20');
    a fixed top cuts the title over an offset text."""
    seen = _extents(monkeypatch)
    y = scale * np.sin(X / 15) + offset
    figures.cycle_panel([("left", X, y, 0.1 * np.abs(y) + 0.01 * scale, figures.LEFT, "-")], "Hip flexion moment",
                        "flexion, N m/kg", (X, y * 0.9, np.full_like(X, 0.2 * scale)), [(60.0, figures.LEFT, "-")])
    figures.lines([("model ZMP", X / 50, y), ("plates", X / 50, y[::-1])], "ZMP x (the paper's Fig. 2)", "s", "m")
    figures.spm_panel(np.sin(X / 10) * 4 * scale, 3.1 * scale, [(10, 20, 0.01)], "knee flexion: SPM{t} of B - A")
    assert len(seen) == 3
    for (x0, y0, x1, y1), (w, h) in seen:
        assert 0.0 <= x0 <= 0.15, (x0, scale, offset)
        assert y0 >= 0.0 and x1 <= w and y1 <= h, ((x0, y0, x1, y1), (w, h))


def test_a_figure_is_drawn_once(monkeypatch):
    """A panel is drawn once (into its SVG), not twice as savefig's bbox_inches="tight" does
    (once to measure, once to write): the layout is fitted before, from the labels' text."""
    draws, draw = [], matplotlib.figure.Figure.draw

    def spy(fig, renderer):
        draws.append(renderer)
        return draw(fig, renderer)
    monkeypatch.setattr(matplotlib.figure.Figure, "draw", spy)
    svg = figures.cycle_panel([("left", X, np.sin(X / 15), None, figures.LEFT, "-")], "Knee flexion", "deg")
    assert svg.startswith("<svg") and len(draws) == 1


def test_the_same_data_draw_the_same_bytes_and_two_figures_share_no_id():
    """matplotlib names clip paths and markers from a random salt; the figures rename them after
    their own content, so one panel drawn twice is the same bytes, and another panel of the
    same page shares none of its names (a clip path must not point into another figure)."""
    import re
    a = [("left", X, np.sin(X / 15), 0.1 + 0 * X, figures.LEFT, "-")]
    b = [("left", X, np.cos(X / 15), 0.1 + 0 * X, figures.LEFT, "-")]
    first, again, other = (figures.cycle_panel(c, "Knee flexion", "deg") for c in (a, a, b))
    assert first == again
    names = [set(re.findall(r'id="(f[0-9a-f]{10}_[0-9]+)"', svg)) for svg in (first, other)]
    assert names[0] and names[1] and not names[0] & names[1]
    assert all(f'url(#{n})' in first or f'href="#{n}"' in first for n in names[0])


def test_a_legend_drawn_first_in_a_process_is_the_legend_drawn_after_a_panel():
    """A page's worker may draw a legend before any panel: its text stays text then too (set
    by the first panel instead, it was drawn as glyph paths, 3 times the bytes)."""
    import subprocess
    import sys
    code = ("from pipeline.report import figures; "
            "import sys; sys.stdout.write(figures.legend_strip([('left', figures.LEFT, '-'), ('band', "
            "figures.REFERENCE, 'band')]))")
    fresh = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    figures.cycle_panel([("left", X, np.sin(X / 15), None, figures.LEFT, "-")], "Knee flexion", "deg")
    after = figures.legend_strip([("left", figures.LEFT, "-"), ("band", figures.REFERENCE, "band")])
    assert fresh == after and "<text" in fresh
