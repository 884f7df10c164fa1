"""Loaders: one reader per on-disk layout, for the real and the synthetic strawberry data sets.

Every source is read into *records*, Detectron-2 dataset dicts (``file_name``,
``image_id``, ``height``, ``width``, ``annotations``) whose ``file_name`` points at a
local file, plus a few keys of the lab (``source``: the annotation file, ``split``
where a split folder says so, ``group``: the picture a record derives from, and the
side files of a sample). Layouts read:

- **StrawDI** (:mod:`.sdi`, ``load_sdi``): the imanlab key-point JSONs (one per image,
  ``file_name`` an absolute path on the authors' machine such as
  ``/data/picking_point/StrawDI_Db1/test/img/223.png``) from a ``.zip`` or a folder,
  remapped onto a local image root laid out as StrawDI_Db1 (``<split>/img/N.png``,
  ``<split>/label/N.png`` grey-level instance masks). The semi-synthetic Dataset-2
  (``img/<id>_<light>.png`` + ``json/<id>_<light>.json``) is the same code path.
- **Dyson / P1 Dataset-1** (:mod:`.dataset1_layout`): one sample by ``read_dataset1_sample``
  (depth, image, camera, annotations, weights, truth), all samples as records by
  ``load_dyson``; the synthetic Dataset-1 is written in the same layout.
- **COCO** files written by :mod:`lab.conversion`, registered with Detectron-2 by
  ``register_datasets`` / ``register_coco_split`` (:mod:`.detectron`).

Switching from the synthetic to the real data is a change of root, nothing else.
Bad input raises :class:`AnnotationError` naming the file and the problem, or, with
``skip_bad=True``, the file is skipped and listed in :attr:`LoadResult.skipped`.
Archive junk (``__MACOSX/``, AppleDouble ``._*``, ``.DS_Store``) is skipped and counted.
"""

from __future__ import annotations

import os

from .archive import is_junk, iter_annotation_files, junk_counts, junk_kind
from .dataset1_layout import (STEM_SUFFIXES, Dataset1Sample, dataset1_stems, load_dyson, read_dataset1_sample, read_depth,
                              read_label, sample_stem)
from .detectron import register_coco_split, register_datasets
from .records import SPLITS, AnnotationError, LoadResult, candidate_paths, parse_record, remap_file_name, validate_record
from .sdi import (SDI_TEST_COUNTS, SDI_TEST_SHA256, LABEL_DISAGREEMENT_ACTIONS, attach_label_masks, is_published_test_zip, instances_from_mask, load_sdi, load_sdi_root, read_instance_mask,
                  sdi_root_splits)
from .coco_files import coco_image_root, resolve_image, write_coco_subset

__all__ = [
    "AnnotationError",
    "LoadResult",
    "SPLITS",
    "is_junk",
    "junk_kind",
    "junk_counts",
    "iter_annotation_files",
    "parse_record",
    "validate_record",
    "remap_file_name",
    "candidate_paths",
    "SDI_TEST_COUNTS",
    "SDI_TEST_SHA256",
    "is_published_test_zip",
    "load_sdi",
    "load_sdi_root",
    "LABEL_DISAGREEMENT_ACTIONS",
    "sdi_root_splits",
    "attach_label_masks",
    "load_dyson",
    "load_dataset",
    "Dataset1Sample",
    "dataset1_stems",
    "sample_stem",
    "STEM_SUFFIXES",
    "read_dataset1_sample",
    "read_depth",
    "read_label",
    "read_instance_mask",
    "instances_from_mask",
    "register_datasets",
    "register_coco_split",
    "coco_image_root",
    "write_coco_subset",
    "resolve_image",
]


def load_dataset(fmt: str, root: str | os.PathLike, *, images: str | os.PathLike | None = None,
                 skip_bad: bool = False) -> LoadResult:
    """Dispatch: ``fmt`` ``"dyson"`` -> :func:`load_dyson`, ``"sdi"`` -> :func:`load_sdi`."""
    if fmt == "dyson":
        return load_dyson(root, skip_bad=skip_bad)
    if fmt == "sdi":
        return load_sdi(root, images=images, skip_bad=skip_bad)
    raise ValueError(f"unknown data-set format {fmt!r} (choose 'sdi' or 'dyson')")
