"""The pages' HTML pieces: escaped text, table cells as the pages show values, and tables whose
rows a test can find by their key (``data-row``)."""
from __future__ import annotations

import html

import numpy as np
import pandas as pd


def esc(x) -> str:
    """Text made safe for HTML."""
    return html.escape(str(x))


def cell(v) -> str:
    """A value as a table cell shows it: yes/no, 2 decimals (3 significant digits under 0.01),
    blank for NaN or None, HTML-escaped text."""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        return "" if np.isnan(v) else f"{v:.3g}" if abs(v) < 0.01 and v != 0 else f"{v:.2f}"
    return esc("" if v is None else v)


def table(df: pd.DataFrame, key: list | None = None, links: dict | None = None, name: str = "") -> str:
    """An HTML table; ``key`` columns name each row (data-row="name:a|b", a test finds a row by it),
    ``links`` column -> href per row."""
    if df.empty:
        return "<p><em>none</em></p>"
    head = "".join(f"<th>{esc(c)}</th>" for c in df.columns)
    rows = []
    for i, r in enumerate(df.itertuples(index=False)):
        attr = f' data-row="{esc(name + ":" + "|".join(str(getattr(r, k)) for k in key))}"' if key else ""
        cells = []
        for c, v in zip(df.columns, r):
            text = cell(v)
            if links and c in links and links[c][i]:
                text = f'<a href="{esc(links[c][i])}">{text}</a>'
            cls = ' class="num"' if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) else ""
            cells.append(f"<td{cls}>{text}</td>")
        rows.append(f"<tr{attr}>{''.join(cells)}</tr>")
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>"
