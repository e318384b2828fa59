"""A query's result (an Arrow table) as text, with one spelling of NULL per format.

table: aligned columns (a cell cut at WIDTH characters), NULL as ``NULL`` (a float NaN stays ``nan``: it is a value, not a missing
one), the rows left out counted; csv: NULL as an empty field; json: NULL as ``null`` (and NaN too,
which JSON cannot spell).
"""
from __future__ import annotations

import csv as _csv
import decimal
import io
import json
import math

import pyarrow as pa

NULL = "NULL"
WIDTH = 60          # characters a cell shows in table format; csv and json give every one


def _nested(v) -> str:
    """A list, struct or map as JSON (null inside), in table and csv cells alike."""
    return json.dumps(_plain(v), default=str)


def _cell(v) -> str:
    if v is None:
        return NULL
    if isinstance(v, float):
        return f"{v:.6g}"
    text = (_nested(v) if isinstance(v, (list, dict, tuple)) else str(v)).replace("\n", "\\n")
    return text if len(text) <= WIDTH else text[:WIDTH - 3] + "..."


def table(result: pa.Table, limit: int = 200) -> str:
    """The first ``limit`` rows (0: all) as aligned text, then how many were left out."""
    n = result.num_rows
    if n == 0:
        return f"0 rows (columns: {', '.join(result.column_names)})\n"
    shown = result.slice(0, limit) if limit else result
    cols = [[name] + [_cell(v) for v in shown.column(i).to_pylist()] for i, name in enumerate(result.column_names)]
    widths = [max(map(len, c)) for c in cols]
    lines = ["  ".join(c[r].rjust(w) for c, w in zip(cols, widths)).rstrip() for r in range(shown.num_rows + 1)]
    if shown.num_rows < n:
        rest = n - shown.num_rows
        lines.append(f"{rest} more row{'s' if rest > 1 else ''} (use --format csv or --limit)")
    return "\n".join(lines) + "\n"


def _plain(v):
    """A value as JSON takes it: NaN and infinities as None, decimals as numbers (dates and the
    like go by str)."""
    if isinstance(v, decimal.Decimal):
        v = float(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def csv(result: pa.Table) -> str:
    """RFC 4180 text, floats to full precision."""
    buf = io.StringIO()
    w = _csv.writer(buf, lineterminator="\n")
    w.writerow(result.column_names)
    for row in zip(*(c.to_pylist() for c in result.columns)):
        w.writerow(["" if v is None else f"{v!r}" if isinstance(v, float) else
                    _nested(v) if isinstance(v, (list, dict, tuple)) else v for v in row])
    return buf.getvalue()


def json_records(result: pa.Table) -> str:
    return json.dumps([_plain(r) for r in result.to_pylist()], indent=1, default=str) + "\n"
