"""Unit strings found in capture files, as factors to SI."""
from __future__ import annotations

_LENGTH = {"m": 1.0, "mm": 1e-3, "cm": 1e-2, "dm": 0.1, "in": 0.0254, "inch": 0.0254, "ft": 0.3048}


def length_factor(unit: str, default: float = 1e-3) -> float:
    """Metres per unit of ``unit`` ('mm' -> 0.001); ``default`` when unknown or empty."""
    return _LENGTH.get(unit.strip().lower(), default)


def moment_length_factor(unit: str, default: float) -> float:
    """Metres per length unit of a moment unit ('Nmm', 'N.mm', 'N mm' -> 0.001; 'Nm' -> 1)."""
    u = unit.strip().lower().replace(".", "").replace(" ", "").replace("*", "").replace("·", "")
    if u.startswith("n") and u[1:] in _LENGTH:
        return _LENGTH[u[1:]]
    return default
