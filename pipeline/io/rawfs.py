"""RAW, the capture folder, read where it lies: a local path, or an fsspec URL such as
``s3://bucket/lab`` (``pip install 'gaitware[s3]'``), ``gs://...`` or ``file:///...``.

The pipeline only reads RAW. A capture under a URL is fetched into a temporary folder with the
files its reader looks for beside it (an OpenSim TRC's ``_grf.mot`` and ExternalLoads ``.xml``),
read there and the copies removed; a local RAW is read in place.
"""
from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path, PurePosixPath


def is_url(raw) -> bool:
    return "://" in str(raw)


def _fs(raw: str):
    try:
        import fsspec
        return fsspec.core.url_to_fs(raw)
    except (ImportError, ValueError) as exc:
        scheme = str(raw).split("://", 1)[0]
        raise ValueError(f"RAW {raw}: no filesystem for '{scheme}://' ({exc}); s3:// needs "
                         "pip install 'gaitware[s3]'") from None


def root(raw):
    """RAW as given to the stages: a resolved Path, or the URL without a trailing slash."""
    return str(raw).rstrip("/") if is_url(raw) else Path(raw).resolve()


def is_dir(raw) -> bool:
    if not is_url(raw):
        return Path(raw).is_dir()
    fs, path = _fs(raw)
    return fs.isdir(path)


def discover(raw, extensions: tuple) -> list[str]:
    """Relative paths (POSIX) of every file under RAW with one of ``extensions`` (lower case,
    with the dot), sorted; files and folders whose name starts with a dot are left out."""
    if is_url(raw):
        fs, base = _fs(raw)
        base = base.rstrip("/")
        rels = [PurePosixPath(p[len(base):].lstrip("/")) for p in fs.find(base)]
    else:
        base = Path(raw)
        rels = [PurePosixPath(p.relative_to(base).as_posix()) for p in base.rglob("*") if p.is_file()]
    return sorted(r.as_posix() for r in rels
                  if r.suffix.lower() in extensions and not any(s.startswith(".") for s in r.parts))


def read_text(raw, relpath: str) -> str | None:
    """The text of RAW/relpath, or None if there is no such file."""
    if not is_url(raw):
        p = Path(raw) / relpath
        return p.read_text() if p.is_file() else None
    fs, base = _fs(raw)
    p = f"{base.rstrip('/')}/{relpath}"
    return fs.cat_file(p).decode() if fs.isfile(p) else None


def companions(relpath: str) -> list[str]:
    """The files a capture's reader may look for beside it: a TRC's ground reactions with their
    ExternalLoads and OpenSim's inverse kinematics of it (``_ik.mot``)."""
    p = PurePosixPath(relpath)
    if p.suffix.lower() != ".trc":
        return []
    return [str(p.with_name(p.stem + s)) for s in ("_grf.mot", "_grf.xml", ".mot", ".xml", "_ik.mot")]


@contextlib.contextmanager
def local(raw, relpath: str):
    """A local path to RAW/relpath for the block (a temporary copy, with its companions, when
    RAW is a URL)."""
    if not is_url(raw):
        yield Path(raw) / relpath
        return
    fs, base = _fs(raw)
    base = base.rstrip("/")
    with tempfile.TemporaryDirectory(prefix="gaitware-raw-") as tmp:
        for rel in [relpath] + companions(relpath):
            src = f"{base}/{rel}"
            if rel == relpath or fs.isfile(src):
                fs.get_file(src, str(Path(tmp) / PurePosixPath(rel).name))
        yield Path(tmp) / PurePosixPath(relpath).name
