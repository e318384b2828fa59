"""Figures for the reports, as inline SVG (matplotlib's Agg backend: no display, no network).

Each function takes arrays and labels and returns one ``<svg>`` element as text; the report
embeds it in its page, so a page is one self-contained file.
"""
from __future__ import annotations

import io

import numpy as np

COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#7f7f7f")


def _svg(fig) -> str:
    import matplotlib.pyplot as plt
    buf = io.StringIO()
    # no date or creator: the same data draw the same page
    fig.savefig(buf, format="svg", bbox_inches="tight", metadata={"Date": None, "Creator": None, "Format": None,
                                                                   "Type": None})
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _axes(title: str, xlabel: str, ylabel: str, size=(5.2, 2.8)):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    plt.rcParams["svg.fonttype"] = "none"       # text stays text: smaller files, searchable pages
    fig, ax = plt.subplots(figsize=size)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel(ylabel, fontsize=9)
    ax.tick_params(labelsize=8)
    ax.grid(alpha=0.3)
    return fig, ax


def bands(x: np.ndarray, series: list, title: str, xlabel: str, ylabel: str) -> str:
    """Curves with shaded bands: series = [(label, mean (n,), sd (n,) or None), ...]."""
    fig, ax = _axes(title, xlabel, ylabel)
    for (label, mean, sd), c in zip(series, COLOURS):
        ax.plot(x, mean, color=c, lw=1.5, label=label)
        if sd is not None:
            ax.fill_between(x, mean - sd, mean + sd, color=c, alpha=0.2, lw=0)
    if series:
        ax.legend(fontsize=8, frameon=False)
    return _svg(fig)


def lines(series: list, title: str, xlabel: str, ylabel: str, styles: list | None = None) -> str:
    """Lines series = [(label, x (n,), y (n,)), ...], each with an optional matplotlib style."""
    fig, ax = _axes(title, xlabel, ylabel)
    for i, (label, x, y) in enumerate(series):
        style = styles[i] if styles else "-"
        ax.plot(x, y, style, color=COLOURS[i % len(COLOURS)], lw=1.3, ms=3, label=label)
    if series:
        ax.legend(fontsize=8, frameon=False)
    return _svg(fig)
