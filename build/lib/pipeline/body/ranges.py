"""The values an option can take: each physical option's range, in the unit its name says.

The command line checks every value against these before any stage runs (an invalid value is a
usage error that changes nothing), and the fit checks a subject.toml's the same way.
"""
from __future__ import annotations

import math

# name: (low, high, unit, what it is, low end excluded)
RANGES = {
    "mass_kg": (10.0, 400.0, "kg", "a body mass", False),
    "height_m": (0.5, 2.6, "m", "a stature", False),
    "load_kg": (0.0, 100.0, "kg", "a carried mass", True),
    "force_threshold_n": (1.0, 2000.0, "N", "a force-plate threshold", False),
    "cutoff_hz": (0.0, 100.0, "Hz", "a low-pass cutoff (0: none)", False),
    "gain_k": (0.0, 1.0, "", "the paper's gain K", True),
    "tolerance_mm": (0.0, 100.0, "mm", "a ZMP tolerance", True),
    "iterations": (1, 1000, "", "a number of iterations", False),
    "period_s": (0.3, 10.0, "s", "a gait cycle's duration", False),
    "step_length_m": (0.05, 1.5, "m", "a step length", False),
    "repeat_steps": (1, 100, "", "a number of steps", False),
    "footsteps": (2, 100, "", "a number of footsteps", False),
    "swing_s": (0.1, 5.0, "s", "a single-support duration", False),
    "double_support_s": (0.0, 5.0, "s", "a double-support duration", False),
    "dt_s": (0.001, 0.2, "s", "a sample step", False),
    "stair_rise_m": (-0.4, 0.4, "m", "a stair rise", False),
    "stair_run_m": (0.1, 1.0, "m", "a stair run", False),
    "stair_steps": (1, 50, "", "a number of stairs", False),
    "jobs": (0, 1024, "", "a number of workers (0: every core)", False),
    "rows": (0, 10**9, "", "a number of rows (0: all)", False),
}


def problem(name: str, value) -> str | None:
    """Why ``value`` is not a valid ``name`` (a key of RANGES), or None when it is."""
    lo, hi, unit, what, open_low = RANGES[name]
    u = f" {unit}" if unit else ""
    counted = isinstance(lo, int) and isinstance(hi, int)      # a count takes whole numbers only
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (counted and value != int(value)) or not (lo < value if open_low else lo <= value) or value > hi:
        low = f"more than {lo:g}" if open_low else f"{lo:g}"
        shown = f"{value:.12g}" if isinstance(value, (int, float)) and not isinstance(value, bool) else repr(value)
        text = f"{shown}{u} is not {what} ({low} to {hi:g}{u})"
        if name == "height_m" and isinstance(value, (int, float)) and lo <= value / 100 <= hi:
            text += f"; in centimetres? give {value / 100:g}"
        return text
    return None
