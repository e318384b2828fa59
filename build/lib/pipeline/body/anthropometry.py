"""Segment inertia parameters from body mass and segment lengths (de Leva 1996).

de Leva P. (1996) Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters.
J Biomech 29(9):1223-1230, Table 4: per segment and sex, the mass as % of body mass, the centre
of mass as % of the segment length from the first endpoint, and the radii of gyration as % of
the length about the sagittal (antero-posterior), transverse (medio-lateral) and longitudinal
axes. The table is data: ``schema/anthropometry/de_leva_1996.tsv``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.io import resources

TABLE = resources.schema_path("anthropometry", "de_leva_1996.tsv")
SEXES = ("F", "M")


@dataclass(frozen=True)
class DeLevaRow:
    mass_fraction: float       # of body mass
    com_fraction: float        # of segment length, from the first endpoint
    r_sagittal: float          # radii of gyration, fractions of segment length
    r_transverse: float
    r_longitudinal: float


def read_de_leva(path: Path = TABLE) -> dict[tuple[str, str], DeLevaRow]:
    """{(segment, sex): row} from the de Leva table (percent columns turned into fractions)."""
    lines = [ln.split("\t") for ln in path.read_text().splitlines() if ln.strip()]
    out = {}
    for cells in lines[2:]:
        name = cells[0].strip()
        vals = [float(c) / 100.0 for c in cells[3:13]]
        for k, sex in enumerate(SEXES):
            out[(name, sex)] = DeLevaRow(vals[0 + k], vals[2 + k], vals[4 + k], vals[6 + k], vals[8 + k])
    return out


def segment_inertia(body_mass_kg: float, length_m: float, row: DeLevaRow, from_proximal: bool = True,
                    long_axis: str = "y") -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass (m, segment frame) and principal inertia about the CoM (kg m^2).

    The segment frame is ISB's: x anterior, y superior, z right, origin at the proximal joint; a
    limb runs from the origin down -y (``long_axis="y"``); the foot runs forward along +x from
    its first endpoint (``long_axis="x"``; the caller shifts it to the heel). ``from_proximal``
    says whether de Leva's first endpoint is the origin (limbs) or the far end (trunk, head,
    whose first endpoint is the top). I = m (r L)^2 about each axis (de Leva 1996, Table 4).
    """
    m = row.mass_fraction * body_mass_kg
    f = row.com_fraction if from_proximal else 1.0 - row.com_fraction
    i_sag = m * (row.r_sagittal * length_m) ** 2
    i_trans = m * (row.r_transverse * length_m) ** 2
    i_long = m * (row.r_longitudinal * length_m) ** 2
    if long_axis == "x":
        com = np.array([f * length_m, 0.0, 0.0])
        inertia = np.array([i_long, i_sag, i_trans])
    else:
        # a limb hangs below its origin; the trunk and head rise above theirs
        sign = -1.0 if from_proximal else 1.0
        com = np.array([0.0, sign * f * length_m, 0.0])
        inertia = np.array([i_sag, i_long, i_trans])
    return m, com, inertia
