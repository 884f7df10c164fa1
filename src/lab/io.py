"""Atomic file output: write to a temporary sibling, then rename.

Nothing half-written is ever left at the final path, whatever fails in between. Also the
one reader of an image file as RGB (:func:`read_rgb`) and the nested-key lookup of metric
dicts (:func:`get_path`, :func:`flatten`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = ["atomic_path", "atomic_dir", "write_json", "write_text", "read_json", "to_jsonable", "read_rgb",
           "get_path", "flatten"]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with atomic_path(d / "x.txt") as tmp:
    ...     _ = tmp.write_text("hi")
    >>> (d / "x.txt").read_text()
    'hi'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    tmp.chmod(0o644)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder next to ``path``; it replaces ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; a data folder is not
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays and paths (recursively) to plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json(path: str | os.PathLike, obj: Any, *, indent: int = 2) -> Path:
    """Write ``obj`` as JSON atomically; numpy types are converted."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(to_jsonable(obj), indent=indent) + "\n")
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def read_json(path: str | os.PathLike) -> Any:
    """Read JSON; a parse error names the file."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from exc


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB; ValueError naming the file when it cannot be read.

    >>> import tempfile, pathlib
    >>> bad = pathlib.Path(tempfile.mkdtemp()) / "x.png"
    >>> _ = bad.write_text("not a picture")
    >>> read_rgb(bad)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ValueError: .../x.png: cannot read the image (missing or not an image file)
    """
    import cv2

    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.is_file() else None
    if img is None:
        raise ValueError(f"{path}: cannot read the image (missing or not an image file)")
    return img[:, :, ::-1].copy()


def get_path(d: Any, path: str | tuple | list, default: Any = None) -> Any:
    """The value of nested dicts at ``path`` ("a.b.c", or a sequence of keys); ``default``
    where a key is missing or a value on the way is no dict.

    >>> m = {"p2": {"all": {"map50": 61.5}}, "n": 3}
    >>> get_path(m, "p2.all.map50"), get_path(m, ("p2", "all", "map50")), get_path(m, "n.x"), get_path(m, "q", 0)
    (61.5, 61.5, None, 0)
    """
    for k in (path.split(".") if isinstance(path, str) else path):
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts -> one dict of dotted keys (the inverse of :func:`get_path`'s lookup).

    >>> flatten({"a": {"b": 1, "c": {"d": 2}}, "e": 3})
    {'a.b': 1, 'a.c.d': 2, 'e': 3}
    """
    out: dict[str, Any] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = d
    return out
