"""Annotation files in a ``.zip`` or a folder, with archive junk skipped and counted."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path, PurePosixPath
from typing import Iterator

from .records import SPLITS, AnnotationError

__all__ = ["is_junk", "junk_kind", "junk_counts", "iter_annotation_files"]

#: the kinds of archive junk, as :func:`junk_kind` names them
JUNK_KINDS: tuple[str, ...] = ("macosx", "ds_store", "appledouble")


def is_junk(name: str) -> bool:
    """True for archive junk: anything under ``__MACOSX/``, AppleDouble ``._*``, ``.DS_Store``.

    >>> [is_junk(n) for n in ("__MACOSX/test/json/._1.json", "test/.DS_Store", "test/json/1.json")]
    [True, True, False]
    """
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if not parts:
        return False
    return "__MACOSX" in parts or parts[-1].startswith("._") or parts[-1] == ".DS_Store"


def junk_kind(name: str) -> str | None:
    """Which junk ``name`` is (``macosx``: under ``__MACOSX/``; ``ds_store``; ``appledouble``:
    ``._*`` elsewhere), or None when it is no junk.

    >>> [junk_kind(n) for n in ("__MACOSX/t/._1.json", "t/.DS_Store", "t/._1.json", "t/1.json")]
    ['macosx', 'ds_store', 'appledouble', None]
    """
    if not is_junk(name):
        return None
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if "__MACOSX" in parts:
        return "macosx"
    return "ds_store" if parts[-1] == ".DS_Store" else "appledouble"


def junk_counts(junk: list[str]) -> dict[str, int]:
    """``{kind: n}`` of the junk names a reader skipped (every kind of :data:`JUNK_KINDS`)."""
    kinds = [junk_kind(j) for j in junk]
    return {k: kinds.count(k) for k in JUNK_KINDS}


def iter_annotation_files(path: str | os.PathLike, *, junk: list | None = None) -> Iterator[tuple[str, str, bytes]]:
    """Yield ``(display_name, member, raw bytes)`` of every ``*.json`` in a ``.zip`` or folder.

    ``member`` is the path inside the archive / folder (posix). Junk entries are not
    yielded; their names are appended to ``junk`` when given. Sorted by member name.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: annotations not found")
    if path.is_file() and zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as zf:
            for info in sorted(zf.infolist(), key=lambda i: i.filename):
                if info.is_dir():
                    continue
                if is_junk(info.filename):
                    if junk is not None:
                        junk.append(info.filename)
                    continue
                if info.filename.lower().endswith(".json"):
                    yield f"{path}:{info.filename}", info.filename, zf.read(info)
        return
    if path.is_file():
        if path.suffix.lower() != ".json":
            raise AnnotationError(path, "neither a .zip archive, a folder nor a .json file")
        yield str(path), path.name, path.read_bytes()
        return
    files = [f for d in _annotation_dirs(path) for f in sorted(d.rglob("*"))]
    for f in files:
        if f.is_dir():
            continue
        rel = f.relative_to(path).as_posix()
        if is_junk(rel):
            if junk is not None:
                junk.append(rel)
            continue
        if f.suffix.lower() == ".json":
            yield str(f), rel, f.read_bytes()


def _annotation_dirs(root: Path) -> list[Path]:
    """The folders holding annotation JSONs: ``root/json``, else ``root/<split>/json``, else ``root``
    (so that side files such as a data set's ``index.json`` are never taken for annotations)."""
    if (root / "json").is_dir():
        return [root / "json"]
    split_dirs = [root / s / "json" for s in SPLITS if (root / s / "json").is_dir()]
    return split_dirs or [root]


