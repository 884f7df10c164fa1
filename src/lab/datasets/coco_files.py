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

__all__ = ["coco_image_root", "resolve_image", "write_coco_subset"]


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


def write_coco_subset(json_file: str | os.PathLike, image_ids, out: str | os.PathLike) -> Path:
    """Write the images ``image_ids`` of the COCO file ``json_file`` (and their annotations) to ``out``,
    its ``info.image_root`` rewritten so that the subset resolves to the same pictures from its own folder.
    Written atomically (no partial file); returns ``out``.

    >>> import tempfile; d = Path(tempfile.mkdtemp()); (d / "a").mkdir()
    >>> _ = (d / "a" / "x.json").write_text(json.dumps({"info": {"image_root": "pics"}, "categories": [],
    ...     "images": [{"id": 1}, {"id": 2}], "annotations": [{"id": 5, "image_id": 2}]}))
    >>> sub = write_coco_subset(d / "a" / "x.json", [2], d / "b" / "y.json")
    >>> coco_image_root(sub) == (d / "a" / "pics").resolve(), json.loads(sub.read_text())["annotations"]
    (True, [{'id': 5, 'image_id': 2}])
    """
    from ..io import write_json

    json_file, out = Path(json_file), Path(out)
    coco = json.loads(json_file.read_text())
    keep = {int(i) for i in image_ids}
    out.parent.mkdir(parents=True, exist_ok=True)
    root = os.path.relpath(coco_image_root(json_file, coco), out.resolve().parent)
    write_json(out, dict(coco, info=dict(coco.get("info") or {}, image_root=root),
                         images=[im for im in coco["images"] if int(im["id"]) in keep],
                         annotations=[a for a in coco["annotations"] if int(a["image_id"]) in keep]), indent=None)
    return out
