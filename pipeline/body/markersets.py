"""Marker sets: which labels play which anatomical role (``schema/markersets/*.toml``), and how a
capture's labels, spelled as its lab spells them, are matched to a set's.

A set's label and a capture's match when they are equal, equal but for case, named equal by the
lab's ``markers.toml`` aliases, or when both read as the same side and the same landmark of
``schema/markersets/landmarks.toml`` (``LASI``, ``L_ASIS``, ``L.ASIS``, ``LeftASIS``, ``l asis``).
Matched labels are renamed to the set's own (its first alternative), so everything downstream
reads one vocabulary per set.
"""
from __future__ import annotations

import functools
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.body import sides
from pipeline.io import resources, timing

FOLDER = resources.schema_path("markersets")
LANDMARKS_FILE = "landmarks.toml"


class MarkerSetError(ValueError):
    """No known marker set fits the capture's labels."""


def _norm(text: str) -> str:
    return re.sub(r"[^a-z0-9]", "", text.lower())


@functools.cache
def landmarks(folder: Path = FOLDER) -> dict[str, str]:
    """normalised stem -> landmark, from ``landmarks.toml``."""
    table = resources.read_toml(folder / LANDMARKS_FILE)
    return {_norm(s): name for name, spellings in table.items() for s in spellings}


def _key(side: str | None, stem: str) -> tuple[str | None, str]:
    n = _norm(stem)
    return side, landmarks().get(n, n)


_PREFIX = re.compile(r"^(left|right|l|r)[\s._\-]*(.+)$", re.IGNORECASE)
_SUFFIX = re.compile(r"^(.+?)[\s._\-]+(left|right|l|r)$", re.IGNORECASE)
_SUFFIX_WORD = re.compile(r"^(.*[A-Za-z0-9])(Left|Right)$")
_SUFFIX_LOWER = re.compile(r"^(.*[A-Z0-9])([lr])$")


def readings(label: str) -> set[tuple[str | None, str]]:
    """Every (side, landmark) a label may be read as: unsided, or a side prefix (``L``, ``Left``,
    ``L_``, ``l.``) or suffix (``_L``, ``.l``, ``Left``, ``ASISl``) on a stem."""
    side_of = lambda s: "left" if s.lower().startswith("l") else "right"  # noqa: E731
    out = {_key(None, label)}
    m = _PREFIX.match(label)
    if m and _norm(m.group(2)):
        out.add(_key(side_of(m.group(1)), m.group(2)))
    for rx in (_SUFFIX, _SUFFIX_WORD, _SUFFIX_LOWER):
        m = rx.match(label)
        if m and _norm(m.group(1)):
            out.add(_key(side_of(m.group(2)), m.group(1)))
    return out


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
    walks_may_lack: list = field(default_factory=list)   # roles a dynamic trial may lack
    priority: int = 0                                 # breaks ties between sets that fit equally

    def _patterns(self, role: str) -> list[str]:
        pats = self.roles.get(role, [])
        return [pats] if isinstance(pats, str) else list(pats)

    def labels(self, role: str, side: str | None) -> list[str]:
        """The set's labels behind a role on one side (``side`` None for a central role): the
        first alternative of each pattern, the name matched labels are given."""
        tok = self.side[side] if side else ""
        return [p.split("|")[0].replace("{S}", tok) for p in self._patterns(role)]

    def is_sided(self, role: str) -> bool:
        return "{S}" in " ".join(self._patterns(role))

    def role_keys(self, role: str) -> list[tuple[str, str | None]]:
        return [(role, s) for s in sides.NAMES] if self.is_sided(role) else [(role, None)]

    def _slots(self) -> list[tuple[str, list[tuple[str, tuple]]]]:
        """(the set's label, [(alternative label, its (side, landmark))]) for every label a
        role or a cluster names."""
        pats = [p for role in self.roles for p in self._patterns(role)]
        pats += [p for seg in self.clusters.values() for p in seg]
        out, seen = [], set()
        for p in pats:
            for side in (sides.NAMES if "{S}" in p else (None,)):
                tok = self.side[side] if side else ""
                alts = [(a.replace("{S}", tok), _key(side, a.replace("{S}", ""))) for a in p.split("|")]
                if alts[0][0] not in seen:
                    seen.add(alts[0][0])
                    out.append((alts[0][0], alts))
        return out

    def match(self, labels, aliases: dict | None = None) -> dict[str, str]:
        """capture label -> the set's label, for the capture's ``labels`` that play a part in this
        set under another spelling (labels spelled as the set spells them are left out: they
        keep their name). ``aliases``: a lab's own names, capture label -> a label the set or
        landmarks.toml knows."""
        aliases = aliases or {}
        labels = list(labels)
        read = {c: readings(aliases.get(c, c)) for c in labels}
        lower = {}
        for c in labels:
            lower.setdefault(c.lower(), []).append(c)
        taken, filled, rename = set(), set(), {}
        # literal spellings first, for every label, so that no reading takes a label another
        # part of the set names exactly
        for literal in (True, False):
            for canonical, alts in self._slots():
                if canonical in filled:
                    continue
                best = None
                for i, (alt, key) in enumerate(alts):
                    cands = ([(0 if c == alt else 1, c) for c in lower.get(alt.lower(), [])] if literal else
                             [(2 if aliases.get(c) == alt else 3, c) for c in labels
                              if aliases.get(c) == alt or key in read[c]])
                    for rank, c in cands:
                        if c not in taken and (best is None or (i, rank) < best[0]):
                            best = ((i, rank), c)
                if best is not None:
                    taken.add(best[1])
                    filled.add(canonical)
                    if best[1] != canonical:
                        rename[best[1]] = canonical
        return rename

    def missing(self, labels: set[str], dynamic: bool = False) -> list[str]:
        """Required labels absent from ``labels`` (already in the set's spelling); ``dynamic``:
        leave out the roles only a static needs. A requirement ``a|b`` is met by either role."""
        out, skip = [], self._skipped(dynamic)
        for req in self.required:
            options = [r for r in req.split("|") if r not in skip]
            if len(options) < len(req.split("|")):
                continue
            lacks = [[lab for _, side in self.role_keys(r) for lab in self.labels(r, side) if lab not in labels]
                     for r in options]
            if all(lacks):
                out += lacks[0]
        return out

    def _skipped(self, dynamic: bool) -> set:
        return {r for e in self.walks_may_lack for r in e.split("|")} if dynamic else set()

    def n_required(self, dynamic: bool = False) -> int:
        skip = self._skipped(dynamic)
        return sum(len(self.labels(r.split("|")[0], s)) for r in self.required
                   if r.split("|")[0] not in skip for _, s in self.role_keys(r.split("|")[0]))

    def segment_markers(self, labels: set[str]) -> list[tuple[str, str | None, str]]:
        """(segment, side, label) for every present label that rides on a segment."""
        out = []
        for seg, roles in self.segments.items():
            pats = [p for role in roles for p in self._patterns(role)] + list(self.clusters.get(seg, []))
            for p in pats:
                for side in (sides.NAMES if "{S}" in p else (None,)):
                    lab = p.split("|")[0].replace("{S}", self.side[side] if side else "")
                    if lab in labels:
                        out.append((seg, side, lab))
        return sorted(set(out), key=lambda t: (t[0], t[1] or "", t[2]))


def names(folder: Path = FOLDER) -> list[str]:
    """The marker sets of schema/markersets/, by name."""
    return list(load(folder=folder))


@timing.timed("schema")
def load(name: str | None = None, folder: Path = FOLDER) -> dict[str, MarkerSet]:
    sets = {}
    for path in sorted(folder.glob("*.toml")):
        if path.name == LANDMARKS_FILE:
            continue
        d = resources.read_toml(path)
        sets[d["name"]] = MarkerSet(d["name"], d["title"], d["hip"], d["side"], d["required"], d["roles"],
                                    d.get("segments", {}), d.get("clusters", {}), d.get("assumed_widths_m", {}),
                                    d.get("walks_may_lack", []), d.get("priority", 0))
    if name is not None:
        if name not in sets:
            raise MarkerSetError(f"unknown marker set {name!r}; known: {', '.join(sets)}")
        return {name: sets[name]}
    return sets


def identify(labels: set[str], sets: dict[str, MarkerSet] | None = None, aliases: dict | None = None,
             dynamic: bool = False) -> tuple[MarkerSet, dict[str, str]]:
    """The known set whose required labels the capture has, and its renames (MarkerSet.match);
    of several, the one that places the most markers, then the one matched most literally, then
    the set's priority. Else an error naming the closest set and what it lacks. ``dynamic``: a
    walk, which may lack the roles only a static needs (e.g. Plug-in Gait's heel)."""
    sets = sets or load()
    fits, coverage = [], {}
    for ms in sets.values():
        rename = ms.match(labels, aliases)
        present = {rename.get(lab, lab) for lab in labels}
        lacks = ms.missing(present, dynamic)
        coverage[ms.name] = (1.0 - len(lacks) / max(ms.n_required(dynamic), 1), lacks)
        if not lacks:
            fits.append(((len(ms.segment_markers(present)), -len(rename), ms.priority), ms, rename))
    if fits:
        _, ms, rename = max(fits, key=lambda f: f[0])
        return ms, rename
    best = max(sets.values(), key=lambda ms: coverage[ms.name][0])
    share, lacks = coverage[best.name]
    missing = f"{', '.join(lacks[:12])}{' ...' if len(lacks) > 12 else ''}"
    if len(sets) == 1:
        raise MarkerSetError(f"the markers do not fit {best.name} ({best.title}), the one marker set tried: "
                             f"they have {share:.0%} of its required labels and lack {missing}")
    raise MarkerSetError(f"the markers fit no known marker set; closest is {best.name} ({best.title}, "
                         f"{share:.0%} of its required labels), which lacks {missing}")


def rename_arrays(arrays: dict, rename: dict) -> dict:
    """label -> array with the capture's labels renamed to a set's (MarkerSet.match); a label
    the set already uses is not overwritten by a renamed one."""
    out = {k: v for k, v in arrays.items() if k not in rename}
    for k, v in arrays.items():
        if k in rename and rename[k] not in out:
            out[rename[k]] = v
    return out


def marker_arrays(markers: pd.DataFrame, rename: dict | None = None) -> tuple[dict, np.ndarray]:
    """label -> (frames, 3) metres from the long ``markers`` table; and the frame numbers.
    ``rename``: capture label -> a marker set's (markersets.MarkerSet.match)."""
    frames = np.sort(markers["frame"].unique())
    code, labels = pd.factorize(markers["marker"])
    X = np.full((len(labels), len(frames), 3), np.nan)
    X[code, np.searchsorted(frames, markers["frame"].to_numpy())] = markers[["x_m", "y_m", "z_m"]].to_numpy()
    arrays = {str(lab): X[k] for k, lab in enumerate(labels) if np.isfinite(X[k]).any()}
    return (rename_arrays(arrays, rename) if rename else arrays), frames


def present_labels(markers: pd.DataFrame, share: float = 0.5) -> set[str]:
    """Labels seen in more than ``share`` of a capture's frames (a marker that is mostly gaps
    cannot calibrate or identify a set)."""
    if markers is None or markers.empty:
        return set()
    seen = markers[["x_m", "y_m", "z_m"]].notna().all(axis=1).groupby(markers["marker"]).mean()
    return {str(k) for k, v in seen.items() if v > share}
