"""Detectron-2 registration of the COCO files :mod:`lab.conversion` writes (the one place).

One replace rule: a name already registered is removed and registered again, so a
re-run in the same session always reads the current JSON (never a stale catalog entry).
Detectron-2 is imported inside the functions only.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

from .. import schema
from .records import SPLITS

__all__ = ["register_datasets", "register_coco_split"]

_RULE_COLOURS = [(255, 0, 0), (0, 255, 0), (0, 0, 255)]


def _keypoint_connection_rules() -> list[tuple[str, str, tuple[int, int, int]]]:
    return [(schema.KEYPOINT_NAMES[a - 1], schema.KEYPOINT_NAMES[b - 1], _RULE_COLOURS[i % len(_RULE_COLOURS)])
            for i, (a, b) in enumerate(schema.SKELETON)]


def _import_detectron2_data():
    """Import ``detectron2.data`` without the FutureWarning torch prints for Detectron-2
    v0.6's own ``torch.jit.script`` calls (third-party, filtered by its message), which
    would otherwise land in the conversion report."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.script` is deprecated", category=FutureWarning)
        import detectron2.data
        import detectron2.data.datasets  # noqa: F401


def register_coco_split(name: str, json_file: str | os.PathLike, image_root: str | os.PathLike) -> str:
    """Register one COCO JSON (categories 1 pluckable, 2 unpluckable, as :mod:`lab.schema`)
    under ``name`` with the schema's metadata (``thing_classes``, ``keypoint_names``,
    ``keypoint_flip_map``, ``keypoint_connection_rules``); a name already registered is
    replaced. ``file_name`` in the JSON is relative to ``image_root``. Returns ``name``.
    """
    _import_detectron2_data()
    from detectron2.data import DatasetCatalog, MetadataCatalog
    from detectron2.data.datasets import register_coco_instances

    if name in DatasetCatalog.list():
        DatasetCatalog.remove(name)
        MetadataCatalog.remove(name)
    register_coco_instances(name, {}, str(Path(json_file).resolve()), str(Path(image_root).resolve()))
    MetadataCatalog.get(name).set(
        thing_classes=list(schema.CLASSES),
        keypoint_names=list(schema.KEYPOINT_NAMES),
        keypoint_flip_map=[tuple(p) for p in schema.KEYPOINT_FLIP_MAP],
        keypoint_connection_rules=_keypoint_connection_rules(),
    )
    return name


def register_datasets(coco_root: str | os.PathLike, *, prefix: str = "strawberry",
                      image_root: str | os.PathLike | None = None) -> list[str]:
    """Register every ``<coco_root>/<dataset>/<split>.json`` (next to its ``meta.json``)
    through :func:`register_coco_split`.

    Names are ``f"{prefix}_{dataset}_{split}"`` (e.g. ``strawberry_dataset1_train``);
    empty splits are left out. Metadata adds ``images_available`` (from ``meta.json``).
    ``image_root`` is what COCO ``file_name`` is relative to (default: each file's own
    ``info.image_root``, :func:`lab.datasets.coco_image_root`). Returns the registered names.
    """
    _import_detectron2_data()
    from detectron2.data import MetadataCatalog

    from .coco_files import coco_image_root

    coco_root = Path(coco_root)
    names = []
    for meta_file in sorted(coco_root.glob("*/meta.json")):
        meta = json.loads(meta_file.read_text())
        dataset = meta_file.parent.name
        for split in SPLITS:
            json_file = meta_file.parent / f"{split}.json"
            if not json_file.exists() or not meta.get("splits", {}).get(split, {}).get("images", 1):
                continue
            root = image_root if image_root else coco_image_root(json_file)
            name = register_coco_split(f"{prefix}_{dataset}_{split}", json_file, root)
            MetadataCatalog.get(name).set(images_available=bool(meta.get("images_available", True)))
            names.append(name)
    return names
