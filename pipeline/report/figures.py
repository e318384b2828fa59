"""Figures for the reports, as inline SVG (matplotlib's Agg backend: no display, no network).

Each function takes arrays and labels and returns one ``<svg>`` element as text; the report
embeds it in its page, so a page is one self-contained file.
"""
from __future__ import annotations

import hashlib
import io
import re

import numpy as np

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#7f7f7f")


# the room around a panel's axes, inches (bottom, right, top): the x tick labels and label, the
# last x tick label's overhang, the title; the left is fitted to the y tick labels (_fit). Not
# savefig's bbox_inches="tight", which draws every figure twice: 68 against 34 ms a clinical
# panel (measured), most of a capture page's time
MARGINS_IN = (0.46, 0.14, 0.3)
POINT_IN = 1 / 72             # inches a point
TICK_PT = 8                   # the tick labels' size, points


def _tick_labels(axis, limits) -> list:
    """The major tick labels ``axis`` will draw: its locator's ticks within ``limits`` to
    rounding (matplotlib keeps a tick within 1e-10 of the span past either end)."""
    lo, hi = sorted(limits)
    slack = 1e-10 * (hi - lo)
    locs = [v for v in axis.get_majorticklocs() if lo - slack <= v <= hi + slack]
    return axis.get_major_formatter().format_ticks(locs)


def _fit(fig, ax) -> None:
    """Fit the figure's margins to what its one axes will draw, without drawing it.

    The left holds the widest y tick label (measured by the renderer on its text), the ticks
    and the y label; the top holds the title, raised over the y axis's offset text (``1e-6``)
    where the labels need one.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure, its size in inches.
    ax : matplotlib.axes.Axes
        Its axes, with its data, limits and labels set.
    """
    import matplotlib
    from matplotlib.font_manager import FontProperties
    w, h = fig.get_size_inches()
    _tick_labels(ax.yaxis, ax.get_ylim())        # sets the formatter's offset text, if its ticks need one
    if ax.yaxis.get_major_formatter().get_offset():
        fig.subplots_adjust(top=1 - (MARGINS_IN[2] + 1.25 * TICK_PT * POINT_IN) / h)
    texts = _tick_labels(ax.yaxis, ax.get_ylim())        # the ticks of the axes' height as drawn
    renderer, prop = fig.canvas.get_renderer(), FontProperties(size=TICK_PT)
    widest = max((renderer.get_text_width_height_descent(t, prop, ismath=t.count("$") >= 2)[0]
                  for t in texts if t), default=0.0) / fig.dpi
    rc = matplotlib.rcParams
    ticks_in = (rc["ytick.major.size"] + rc["ytick.major.pad"]) * POINT_IN
    label_in = (1.25 * ax.yaxis.label.get_fontsize() + ax.yaxis.labelpad) * POINT_IN if ax.get_ylabel() else 0.0
    fig.subplots_adjust(left=(widest + ticks_in + label_in + 0.06) / w)


def _svg(fig, tight: bool = False) -> str:
    import matplotlib
    import matplotlib.pyplot as plt
    if not tight:
        (ax,) = fig.axes
        _fit(fig, ax)
    buf = io.StringIO()
    # text stays text (smaller files, searchable pages), set here for every figure: set by the
    # first panel instead, a worker's first legend was drawn as glyphs. No date or creator: the
    # same data draw the same page
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        fig.savefig(buf, format="svg", bbox_inches="tight" if tight else None,
                    metadata={"Date": None, "Creator": None, "Format": None, "Type": None})
    plt.close(fig)
    text = buf.getvalue()
    return _stable_ids(text[text.index("<svg"):])


# matplotlib's names for a figure's clip paths, markers, hatches and collections' paths: ten hex
# digits of a hash salted at random (svg.hashsalt unset), so the same data drew other bytes
_MPL_ID = re.compile(r'id="((?:[a-z]+|C[0-9a-f]+_[0-9a-f]+_)[0-9a-f]{10})"')


def _stable_ids(svg: str) -> str:
    """The figure's generated ids renamed after its own content and their order in it: the same
    data draw the same bytes, and two different figures of a page share none of them (one that
    another's clip path pointed into could sit in a closed section). The same figure drawn twice
    shares them, as every figure shares matplotlib's counted ids (``figure_1``), which nothing
    points to."""
    ids = list(dict.fromkeys(_MPL_ID.findall(svg)))
    if not ids:
        return svg
    pattern = re.compile("|".join(map(re.escape, ids)))
    tag = hashlib.sha256(pattern.sub("", svg).encode()).hexdigest()[:10]
    names = {old: f"f{tag}_{k}" for k, old in enumerate(ids)}
    return pattern.sub(lambda m: names[m.group()], svg)


def _axes(title: str, xlabel: str, ylabel: str, size=(5.2, 2.8)):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=size)
    (bottom, right, top), (w, h) = MARGINS_IN, size
    fig.subplots_adjust(bottom=bottom / h, right=1 - right / w, top=1 - top / h)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel(ylabel, fontsize=9)
    ax.tick_params(labelsize=TICK_PT)
    ax.grid(alpha=0.3)
    return fig, ax


def lines(series: list, title: str, xlabel: str, ylabel: str, styles: list | None = None) -> str:
    """Lines series = [(label, x (n,), y (n,)), ...], each with an optional matplotlib style."""
    fig, ax = _axes(title, xlabel, ylabel)
    for i, (label, x, y) in enumerate(series):
        style = styles[i] if styles else "-"
        ax.plot(x, y, style, color=COLOURS[i % len(COLOURS)], lw=1.3, ms=3, label=label)
    if series:
        ax.legend(fontsize=8, frameon=False)
    return _svg(fig)


# clinical gait reports draw the left side red and the right green, a reference grey
LEFT, RIGHT, REFERENCE = "#d62728", "#2ca02c", "#bdbdbd"
SIDE_COLOUR = {"left": LEFT, "right": RIGHT}


def cycle_panel(curves: list, title: str, ylabel: str, reference: tuple | None = None, foot_off: list = (),
                size=(3.1, 2.1)) -> str:
    """One panel of a clinical grid over the gait cycle (x 0-100 %).

    curves = [(label, x (n,), mean (n,), sd (n,) or None, colour, line style)]; reference = (x,
    mean, sd) drawn first as a grey band; foot_off = [(pct, colour, line style)] vertical lines.
    No legend inside the axes (it would cover a curve): a grid shares one ``legend_strip``.
    """
    fig, ax = _axes(title, "% of the gait cycle", ylabel, size)
    if reference is not None:
        x, m, s = reference
        ax.fill_between(x, m - s, m + s, color=REFERENCE, alpha=0.6, lw=0, label="reference ± 1 SD")
    for label, x, mean, sd, colour, style in curves:
        ax.plot(x, mean, style, color=colour, lw=1.4, label=label)
        if sd is not None:
            ax.fill_between(x, mean - sd, mean + sd, color=colour, alpha=0.15, lw=0)
    for pct, colour, style in foot_off:
        ax.axvline(pct, color=colour, ls=style, lw=1.0)
    ax.set_xlim(0, 100)
    ax.axhline(0.0, color="#000", lw=0.5)
    return _svg(fig)


def legend_strip(entries: list) -> str:
    """A grid's shared legend as one small figure: entries = [(label, colour, line style or
    "band")]."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig = plt.figure(figsize=(7.5, 0.35))
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) if s == "band" else plt.Line2D([], [], color=c, ls=s, lw=2)
               for _, c, s in entries]
    fig.legend(handles, [e[0] for e in entries], loc="center", ncol=len(entries), fontsize=8, frameon=False)
    return _svg(fig, tight=True)


def profile_bars(names: list, left: list, right: list, title: str) -> str:
    """The Movement Analysis Profile: each variable's left (red) and right (green) score, deg;
    NaN bars are left out."""
    fig, ax = _axes(title, "", "deg", (7.5, 2.6))
    x = np.arange(len(names))
    ax.bar(x - 0.2, np.nan_to_num(left), 0.4, color=LEFT, label="left")
    ax.bar(x + 0.2, np.nan_to_num(right), 0.4, color=RIGHT, label="right")
    ax.set_xticks(x, names, rotation=35, ha="right", fontsize=7)
    ax.legend(fontsize=8, frameon=False)
    return _svg(fig, tight=True)     # one a page, its rotated names' depth their own


def spm_panel(t: np.ndarray, threshold: float, clusters: list, title: str, size=(3.1, 2.1)) -> str:
    """An SPM{t} over the cycle: the t curve, the critical t (dashed, both tails) and each
    suprathreshold cluster shaded; clusters = [(start node, end node, p)] on a 0-100 % grid of
    len(t) nodes."""
    fig, ax = _axes(title, "% of the gait cycle", "SPM{t}", size)
    x = np.linspace(0, 100, len(t))
    ax.plot(x, t, color="#212121", lw=1.3)
    for sign in (1, -1):
        ax.axhline(sign * threshold, color="#b71c1c", ls="--", lw=1.0)
    scale = 100.0 / (len(t) - 1)
    for start, end, _ in clusters:
        m = (x >= start * scale) & (x <= end * scale)
        ax.fill_between(x[m], 0, t[m], color="#e57373", alpha=0.6, lw=0)
    ax.set_xlim(0, 100)
    return _svg(fig)
