"""Marker sets: which labels play which anatomical role (``schema/markersets/*.toml``)."""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

FOLDER = Path(__file__).resolve().parents[1] / "schema" / "markersets"
SIDES = ("left", "right")


class MarkerSetError(ValueError):
    """No known marker set fits the capture's labels."""


@dataclass(frozen=True)
class MarkerSet:
    name: str
    title: str
    hip: str
    side: dict
    required: list
    roles: dict
    segments: dict
    clusters: dict = field(default_factory=dict)
    assumed_widths_m: dict = field(default_factory=dict)

    def labels(self, role: str, side: str | None) -> list[str]:
        """The labels behind a role on one side (``side`` None for a central role)."""
        pats = self.roles.get(role, [])
        pats = [pats] if isinstance(pats, str) else list(pats)
        tok = self.side[side] if side else ""
        return [p.replace("{S}", tok) for p in pats]

    def is_sided(self, role: str) -> bool:
        pats = self.roles.get(role, [])
        return "{S}" in (pats if isinstance(pats, str) else " ".join(pats))

    def role_keys(self, role: str) -> list[tuple[str, str | None]]:
        return [(role, s) for s in SIDES] if self.is_sided(role) else [(role, None)]

    def missing(self, labels: set[str]) -> list[str]:
        """Required labels absent from ``labels``."""
        out = []
        for role in self.required:
            for _, side in self.role_keys(role):
                out += [lab for lab in self.labels(role, side) if lab not in labels]
        return out

    def segment_markers(self, labels: set[str]) -> list[tuple[str, str | None, str]]:
        """(segment, side, label) for every present label that rides on a segment."""
        out = []
        for seg, roles in self.segments.items():
            pats = []
            for role in roles:
                pats += [(p, "{S}" in p) for p in
                         ([self.roles[role]] if isinstance(self.roles.get(role), str) else self.roles.get(role, []))]
            pats += [(p, "{S}" in p) for p in self.clusters.get(seg, [])]
            for p, sided in pats:
                for side in (SIDES if sided else (None,)):
                    lab = p.replace("{S}", self.side[side]) if side else p
                    if lab in labels:
                        out.append((seg, side, lab))
        return sorted(set(out), key=lambda t: (t[0], t[1] or "", t[2]))


def load(name: str | None = None, folder: Path = FOLDER) -> dict[str, MarkerSet]:
    sets = {}
    for path in sorted(folder.glob("*.toml")):
        d = tomllib.loads(path.read_text())
        sets[d["name"]] = MarkerSet(d["name"], d["title"], d["hip"], d["side"], d["required"], d["roles"],
                                    d.get("segments", {}), d.get("clusters", {}), d.get("assumed_widths_m", {}))
    if name is not None:
        if name not in sets:
            raise MarkerSetError(f"unknown marker set {name!r}; known: {', '.join(sets)}")
        return {name: sets[name]}
    return sets


def identify(labels: set[str], sets: dict[str, MarkerSet] | None = None) -> MarkerSet:
    """The known set with every required label present (most labels used wins); else an error
    naming the closest set and what it lacks."""
    sets = sets or load()
    complete = [ms for ms in sets.values() if not ms.missing(labels)]
    if complete:
        return max(complete, key=lambda ms: (len(ms.segment_markers(labels)), len(ms.required)))
    def coverage(ms):
        need = sum(len(ms.labels(r, s)) for r in ms.required for _, s in ms.role_keys(r))
        return 1.0 - len(ms.missing(labels)) / max(need, 1)
    best = max(sets.values(), key=coverage)
    lacks = best.missing(labels)
    raise MarkerSetError(f"the markers fit no known marker set; closest is {best.name} ({best.title}, "
                         f"{coverage(best):.0%} of its required labels), which lacks "
                         f"{', '.join(lacks[:12])}{' ...' if len(lacks) > 12 else ''}")
