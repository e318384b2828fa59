"""Where gaitware's own data files are: the ``schema/`` folder (table contracts, the digital
human, marker sets, anthropometry, robots, quality checks, named queries).

One accessor for every way gaitware runs: from a checkout or an editable install, ``schema/``
is the repository's folder beside ``pipeline/``; from a built wheel it is the copy the wheel
ships inside the package (``pipeline/schema/``, package data of ``pyproject.toml``).
"""
from __future__ import annotations

import pickle
import tomllib
from functools import cache, lru_cache
from importlib import resources
from pathlib import Path


@cache
def schema_dir() -> Path:
    """The ``schema/`` folder gaitware reads."""
    checkout = Path(__file__).resolve().parents[2] / "schema"
    if (checkout / "tables.toml").is_file():
        return checkout
    installed = Path(str(resources.files("pipeline") / "schema"))
    if not (installed / "tables.toml").is_file():
        raise FileNotFoundError(f"gaitware's schema/ folder is missing (looked in {checkout} and {installed}); "
                                "reinstall gaitware")
    return installed


def schema_path(*parts: str) -> Path:
    """A file or folder under ``schema/``."""
    return schema_dir().joinpath(*parts)


def schema_toml(*parts: str) -> dict:
    """A TOML file under ``schema/``, parsed."""
    return read_toml(schema_path(*parts))


def read_toml(path: Path) -> dict:
    """A TOML file, parsed.

    Parsed once a process for each content it has had: the stages read the same marker sets
    and robots for every capture. Each caller gets a copy of its own.

    Parameters
    ----------
    path : pathlib.Path
        The file (UTF-8, as TOML is).

    Returns
    -------
    dict
        Its tables and values.
    """
    return pickle.loads(_parsed_toml(Path(path).read_bytes()))


@lru_cache(maxsize=64)
def _parsed_toml(content: bytes) -> bytes:
    # keyed by the content, so never stale; kept pickled: unpickling is the cheapest deep copy
    # (a seventh of copy.deepcopy's)
    return pickle.dumps(tomllib.loads(content.decode("utf-8")))
