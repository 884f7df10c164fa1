"""Where the pictures of a COCO file :mod:`lab.conversion` wrote lie: ``info.image_root``.

A converted file records its image root as ``info.image_root``, absolute or relative to the
folder of the JSON file itself, and each ``file_name`` is relative to that root (or absolute),
so a file resolves from any working directory. A file without ``info.image_root`` (hand-made,
or written before the key existed) is read relative to the project root.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["coco_image_root", "resolve_image"]


def coco_image_root(json_file: str | os.PathLike, coco: dict | None = None) -> Path:
    """The absolute image root of the COCO file ``json_file`` (``coco``: its content, if read).

    >>> import tempfile; d = Path(tempfile.mkdtemp())
    >>> _ = (d / "x.json").write_text('{"info": {"image_root": "pics"}, "images": []}')
    >>> coco_image_root(d / "x.json") == (d / "pics").resolve()
    True
    """
    json_file = Path(json_file)
    if coco is None:
        coco = json.loads(json_file.read_text())
    root = (coco.get("info") or {}).get("image_root")
    if root is None:
        from ..config import project_root

        return project_root()
    root = Path(root)
    return (root if root.is_absolute() else json_file.resolve().parent / root).resolve()


def resolve_image(image: dict, *, image_root: str | os.PathLike) -> Path:
    """The local path of one COCO image entry: ``image_root / file_name`` (an absolute name as is)."""
    p = Path(image["file_name"])
    return p if p.is_absolute() else Path(image_root) / p
