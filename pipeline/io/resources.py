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

    Parsed once a process while the file is unchanged (its inode, size and modification and
    change times): the stages read the same marker sets and robots for every capture. Each
    caller gets a copy of its own.

    Parameters
    ----------
    path : pathlib.Path
        The file.

    Returns
    -------
    dict
        Its tables and values.
    """
    path = Path(path).resolve()
    st = path.stat()
    return pickle.loads(_parsed_toml(path, (st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)))


@lru_cache(maxsize=64)
def _parsed_toml(path: Path, version: tuple) -> bytes:
    # kept pickled: unpickling is the cheapest deep copy (a seventh of copy.deepcopy's)
    return pickle.dumps(tomllib.loads(path.read_text()))
