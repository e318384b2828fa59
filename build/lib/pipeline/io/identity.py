"""Who each capture is of: its subject and condition, from a lab's mapping, the file's own
fields, or the folder layout. Pure: capture rows and configuration texts in, identities out.

In this order, per capture:

1. a mapping in the nearest ``gaitware.toml`` (a dataset's root, else RAW's): ``[files]`` globs
   naming a subject, or a ``layout`` pattern such as ``"{subject}/{condition}/{trial}"``;
2. the folder layout, read as labs lay studies out: the file's folder, moved up past condition
   folders (a folder name the vocabulary below knows, e.g. ``Static``, ``Walk``, ``Session 2``,
   or one repeated under sibling folders), is the subject's folder;
3. the file's own subject (``SUBJECTS:NAMES``, Vicon's label prefix, an OpenSim setup's name)
   then splits that folder: captures whose files name different subjects are never one subject;
   a file that names nobody joins the one person its folder's files name only when its
   ``PROCESSING`` body mass is that person's, and stays apart otherwise (``<folder>.unnamed``:
   the person keeps the folder's id); unnamed files of one folder whose body masses differ are
   split by mass.

A subject never spans two subject folders: one person's sessions in two folders are two
subjects, each calibrated by its own static.
"""
from __future__ import annotations

import fnmatch
import hashlib
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import PurePosixPath

CONFIG_NAME = "gaitware.toml"
# folder names of standing trials (ingest reads them as static), and of what was done, not
# who did it (case-insensitive, a number may follow)
STATIC_WORDS = "static|statics|standing|calib|calibration|calibrations|cal|neutral"
CONDITION_WORDS = re.compile(
    rf"^({STATIC_WORDS}|dynamic|dynamics|walk|walks|walking|gait|"
    r"straight|turn|turns|turning|run|runs|running|sprint|stair|stairs|ramp|ramps|slope|slow|fast|normal|"
    r"preferred|selfselected|comfortable|treadmill|overground|barefoot|shod|shoe|shoes|orthosis|orthoses|afo|"
    r"brace|pre|post|preop|postop|baseline|followup|visit|visits|session|sessions|day|days|condition|conditions|"
    r"trial|trials|test|tests|motion|motions|raw|c3d|data|export|exports|processed)\d{0,2}[a-z]?$")
# folder names that look like a subject's code (P01, S_12, sub-3, Patient 4, 017)
SUBJECT_LIKE = re.compile(r"^((sub|subj|subject|patient|pat|participant|part|pt|id|child)\d+[a-z]?|[pscahv]?\d+)$")
MASS_SPLIT_KG = 1.0        # unnamed files of one folder whose body masses differ by more are two people


class IdentityError(ValueError):
    """A gaitware.toml that cannot be read."""


@dataclass(frozen=True)
class Config:
    """A ``gaitware.toml``: where it lies (a folder relative to RAW, '' at its root) and what it says."""
    folder: str
    layout: str | None = None
    files: dict = field(default_factory=dict)        # glob relative to folder -> subject
    subjects: dict = field(default_factory=dict)     # subject -> {mass_kg, height_m, sex, ...}


def read_config(text: str, folder: str) -> Config:
    """Parse a ``gaitware.toml`` (its text, and its folder relative to RAW)."""
    where = f"{folder}/{CONFIG_NAME}" if folder else CONFIG_NAME
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise IdentityError(f"{where}: not valid TOML ({exc})") from None
    layout = d.get("layout")
    if layout is not None and (not isinstance(layout, str) or "{subject}" not in layout):
        raise IdentityError(f"{where}: layout must be a pattern naming {{subject}}, e.g. "
                            "\"{subject}/{condition}/{trial}\"")
    if layout is not None:
        try:
            _layout_regex(layout)
        except (IdentityError, re.error) as exc:
            raise IdentityError(f"{where}: layout {layout!r}: {str(exc).split(': ', 1)[-1]}") from None
    files, subjects = d.get("files", {}), d.get("subjects", {})
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        raise IdentityError(f"{where}: [files] maps a glob to a subject name, e.g. \"P01_*.c3d\" = \"P01\"")
    if not isinstance(subjects, dict) or not all(isinstance(v, dict) for v in subjects.values()):
        raise IdentityError(f"{where}: [subjects.NAME] tables hold what is known of each subject, e.g. mass_kg")
    return Config(folder, layout, files, subjects)


def _layout_regex(layout: str) -> re.Pattern:
    parts = re.split(r"(\{[a-z_*]+\}|\*)", layout.strip("/"))
    rx = ""
    for p in parts:
        if p in ("*", "{*}", "{dataset}", "{session}", "{ignore}"):
            rx += r"[^/]+?" if p != "{session}" else r"(?P<session>[^/]+?)"
        elif p in ("{subject}", "{condition}", "{trial}"):
            rx += rf"(?P<{p[1:-1]}>[^/]+?)"
        elif p.startswith("{"):
            raise IdentityError(f"layout {layout!r}: unknown field {p} (known: {{subject}}, {{condition}}, "
                                "{session}, {trial}, {dataset}, *)")
        else:
            rx += re.escape(p)
        if p.startswith("{") and rx.count(f"?P<{p[1:-1]}>") > 1:
            raise IdentityError(f"layout {layout!r}: {p} named twice")
    return re.compile(rx + r"$")


def _from_config(cfg: Config, relpath: str) -> tuple[str, str | None, str | None] | None:
    """(subject, condition, the subject's folder relative to RAW: the path through a layout's
    {subject} folder, else None) the configuration gives a capture, or None."""
    rel = relpath[len(cfg.folder) + 1:] if cfg.folder else relpath
    for glob, subject in cfg.files.items():
        if fnmatch.fnmatch(rel, glob):
            return subject, None, None
    if cfg.layout:
        stem = str(PurePosixPath(rel).with_suffix(""))
        m = _layout_regex(cfg.layout).match(stem)
        if m:
            g = m.groupdict()
            cond = "/".join(v for v in (g.get("session"), g.get("condition")) if v) or None
            before, after = stem[:m.start("subject")], stem[m.end("subject"):]
            whole = (not before or before.endswith("/")) and after.startswith("/")
            folder = "/".join(p for p in (cfg.folder, stem[:m.end("subject")]) if p) if whole else None
            return g["subject"], cond, folder
    return None


def is_condition(name: str) -> bool:
    n = re.sub(r"[^a-z0-9]", "", name.lower())
    return bool(CONDITION_WORDS.match(n)) and not SUBJECT_LIKE.match(n)


def subject_folders(relpaths: list[str], dataset_of) -> dict[str, tuple[str, str | None]]:
    """relpath -> (its subject folder, the condition folders below it joined by '/', or None).

    A folder is a condition folder when the vocabulary knows its name, or when the same name is
    repeated under two or more parents of the dataset, does not look like a subject's code and
    sits in a folder that is neither a condition nor the dataset's own (``w/Pre/Zoe`` and
    ``w/Post/Zoe`` are two folders of Zoe's, not one condition of everybody's)."""
    parents: dict[tuple[str, str], set] = {}
    for rel in relpaths:
        parts = PurePosixPath(rel).parts[:-1]
        for i in range(1, len(parts)):
            parents.setdefault((dataset_of(rel), parts[i].lower()), set()).add(parts[:i])
    out = {}
    for rel in relpaths:
        parts = list(PurePosixPath(rel).parts[:-1])
        ds = dataset_of(rel)
        cond = []
        # never above the dataset's own folder (parts[0]) nor past a subject-like name
        while len(parts) > 1:
            name = parts[-1]
            n = re.sub(r"[^a-z0-9]", "", name.lower())
            repeated = (len(parents.get((ds, name.lower()), ())) >= 2 and not SUBJECT_LIKE.match(n)
                        and len(parts) > 2 and not is_condition(parts[-2]))
            if not (is_condition(name) or repeated):
                break
            cond.insert(0, parts.pop())
        out[rel] = ("/".join(parts), "/".join(cond) or None)
    return out


def assign(rows: list[dict], configs: dict[str, Config]) -> dict[str, dict]:
    """relpath -> the identity of each capture row (``relpath``, ``subject_name``: what the file
    names, ``body_mass_kg``): ``subject_id``, ``subject_label`` (the subject's name as the files
    or the mapping give it, else its folder's), ``condition``, ``identity_source`` (mapping |
    file | folder) and ``subject_folder``. ``configs``: the gaitware.toml of RAW ('' key) and of
    datasets (their folder name)."""
    dataset_of = lambda rel: rel.split("/")[0] if "/" in rel else ""  # noqa: E731
    folders = subject_folders([r["relpath"] for r in rows], dataset_of)
    out: dict[str, dict] = {}
    groups: dict[str, list[dict]] = {}
    for r in rows:
        rel, ds = r["relpath"], dataset_of(r["relpath"])
        cfg = configs.get(ds) or configs.get("")
        mapped = _from_config(cfg, rel) if cfg else None
        folder, cond = folders[rel]
        if mapped:
            out[rel] = {"subject_id": safe_name(f"{ds or 'default'}.{mapped[0]}"), "subject_label": mapped[0],
                        "condition": mapped[1] or cond, "identity_source": "mapping", "subject_folder": mapped[2]}
            continue
        name = str(r.get("subject_name") or "").strip() or None
        groups.setdefault(folder, []).append({"rel": rel, "name": name, "mass": r.get("body_mass_kg"), "cond": cond})
    for folder, members in groups.items():
        names = sorted({m["name"] for m in members if m["name"]})
        if len(names) == 1:
            # a file naming nobody is that person's only if its body mass says the same
            weighed = {round(float(m["mass"]), 1) for m in members if m["name"] and _positive(m["mass"])}
            for m in members:
                if not m["name"] and _positive(m["mass"]) and any(abs(float(m["mass"]) - x) <= MASS_SPLIT_KG for x in weighed):
                    m["name"] = names[0]
        unnamed = [m for m in members if not m["name"]]
        masses = sorted({round(float(m["mass"]), 1) for m in unnamed if _positive(m["mass"])})
        split_by_mass = len(masses) > 1 and masses[-1] - masses[0] > MASS_SPLIT_KG
        named = {m["name"] for m in members if m["name"]}
        root = "/" not in folder            # the dataset's own folder: its files name their people
        base = folder.replace("/", ".") or "default"
        for m in members:
            parts, source, label = [base], "folder", m["name"] or (None if root else PurePosixPath(folder).name)
            if m["name"] and (len(named) > 1 or root):
                parts.append(m["name"])
                source = "file"
            elif not m["name"] and split_by_mass and _positive(m["mass"]):
                label = f"bodymass_{round(float(m['mass']), 1)}kg"
                parts.append(label)
                source = "file"
            elif not m["name"] and named:
                # beside a named person, a file naming nobody (an export) is apart, and the
                # person keeps the folder's id
                label = "unnamed"
                parts.append(label)
            out[m["rel"]] = {"subject_id": safe_name(".".join(parts)), "subject_label": label,
                             "condition": m["cond"], "identity_source": source, "subject_folder": folder}
    return out


def _positive(v) -> bool:
    try:
        return v is not None and float(v) > 0
    except (TypeError, ValueError):
        return False


def safe_name(text: str, limit: int = 120) -> str:
    """A file-name-safe, SQL-harmless rendering of ``text``; a short hash keeps it unique
    when characters had to be replaced or the name shortened."""
    clean = re.sub(r"[^A-Za-z0-9_.-]", "_", text).strip(".") or "_"
    if clean != text or len(clean) > limit:
        digest = hashlib.sha1(text.encode("utf-8", "surrogateescape")).hexdigest()[:8]
        clean = f"{clean[:limit]}-{digest}"
    return clean
