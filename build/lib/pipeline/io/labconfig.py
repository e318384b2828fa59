"""A lab's own files in RAW, read where RAW lies (a folder or an fsspec URL, pipeline.io.rawfs):

- ``gaitware.toml`` at RAW's root or a dataset's root: who each capture is of
  (pipeline.io.identity) and ``[subjects.NAME]`` records (mass_kg, height_m, sex, ...);
- ``subject.toml`` in a subject's folder: that subject's record;
- ``markers.toml`` at RAW's root, a dataset's root or a subject's folder: the lab's own marker
  names, ``"Lab label" = "LASI"`` (the nearest file wins for a label).
"""
from __future__ import annotations

import tomllib
from pathlib import PurePosixPath

from pipeline.io import identity, rawfs

SUBJECT_FILE = "subject.toml"
MARKERS_FILE = "markers.toml"


class LabConfigError(ValueError):
    """A lab file that cannot be read."""


def gaitware_configs(raw, datasets) -> tuple[dict, dict]:
    """The gaitware.toml of RAW ('' key) and of each dataset: ({scope: Config}, {scope: error})."""
    found, errors = {}, {}
    for scope in [""] + sorted(set(datasets)):
        rel = f"{scope}/{identity.CONFIG_NAME}" if scope else identity.CONFIG_NAME
        text = rawfs.read_text(raw, rel)
        if text is None:
            continue
        try:
            found[scope] = identity.read_config(text, scope)
        except identity.IdentityError as exc:
            errors[scope] = f"{exc}; fix it (docs/capture-folder.md) and run again"
    return found, errors


def subject_record(configs: dict, dataset: str, names: list) -> tuple[dict, str | None, str | None]:
    """gaitware.toml's ``[subjects.NAME]`` for a subject (the dataset's file, else RAW's), NAME
    the first of ``names`` it holds (the name the files give, the subject_id, the folder's);
    where it came from and the NAME."""
    for scope in (dataset, ""):
        cfg = configs.get(scope)
        for name in names:
            if cfg and name and name in cfg.subjects:
                where = f"{scope}/{identity.CONFIG_NAME}" if scope else identity.CONFIG_NAME
                return dict(cfg.subjects[name]), where, name
    return {}, None, None


def subject_toml(raw, folder: str) -> tuple[str | None, str]:
    """The text of the subject folder's subject.toml (None if there is none), and its path."""
    rel = f"{folder}/{SUBJECT_FILE}" if folder else SUBJECT_FILE
    return (rawfs.read_text(raw, rel) if raw else None), rel


def marker_aliases(raw, folder: str) -> dict:
    """label -> label the markers.toml files on the way from RAW's root to ``folder`` give (the
    nearest wins). Either ``[aliases]`` or top-level pairs."""
    if not raw:
        return {}
    parts = PurePosixPath(folder).parts if folder else ()
    aliases = {}
    for i in range(len(parts) + 1):
        rel = "/".join(parts[:i] + (MARKERS_FILE,))
        text = rawfs.read_text(raw, rel)
        if text is None:
            continue
        try:
            d = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise LabConfigError(f"{rel}: not valid TOML ({exc})") from None
        table = d.get("aliases", d)
        bad = [k for k, v in table.items() if not isinstance(v, str)]
        if bad:
            raise LabConfigError(f"{rel}: each entry maps a lab's label to a known one, e.g. \"L.Hip.Front\" = "
                                 f"\"LASI\"; {bad[0]!r} does not")
        aliases.update(table)
    return aliases
