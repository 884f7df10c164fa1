"""The StrawDI layout (imanlab key-point JSONs, ``<split>/img``, ``<split>/label``) and the
semi-synthetic Dataset-2 (``img/<id>_<light>.png`` + ``json/``), which is read the same way."""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath

import numpy as np

from ..masks import mask_to_polygons
from .archive import iter_annotation_files
from .records import (_LIGHT_SUFFIX, AnnotationError, LoadResult, _parse_json, _split_from, locate_record,
                      remap_file_name, validate_record)

__all__ = ["SDI_TEST_COUNTS", "load_sdi", "read_instance_mask", "instances_from_mask"]

#: what the published StrawDI_Db1 test-split key-point file (imanlab ``test.zip``, see
#: ``data/raw/sdi_keypoints/README.md``) holds: the stages check they read all of it
SDI_TEST_COUNTS = {"images": 200, "berries": 1132, "pluckable": 152, "unpluckable": 980}


def load_sdi(
    annotations: str | os.PathLike,
    *,
    images: str | os.PathLike | None = None,
    skip_bad: bool = False,
    check_images: bool | None = None,
) -> LoadResult:
    """Read StrawDI-layout annotations (a ``.zip``, a folder of JSONs, or a data-set root).

    ``annotations`` may be the imanlab ``test.zip``, a folder of ``*.json`` (searched
    recursively), or a data-set root holding ``json/`` or ``<split>/json/`` (then only
    those are read: a root's ``index.json`` is no annotation). ``images``:
    the local image root (StrawDI_Db1 root or the Dataset-2 root); default: the
    annotations folder (or its parent when it is a ``json`` folder). With
    ``check_images`` (default: True when ``images`` is given) a referenced image that
    does not exist is an error. ``split`` comes from a ``train``/``val``/``test`` folder
    in the image or annotation path; records carry ``label_file`` when a StrawDI
    instance mask ``<split>/label/N.png`` sits next to the image.
    """
    annotations = Path(annotations)
    if check_images is None:
        check_images = images is not None
    if images is None:
        base = annotations.parent if annotations.is_file() else annotations
        images = base.parent if base.name == "json" else base
    images = Path(images)
    result = LoadResult()
    for name, member, raw in iter_annotation_files(annotations, junk=result.junk):
        if PurePosixPath(member).name.endswith("_truth.json"):
            continue
        try:
            rec = validate_record(_parse_json(name, raw), name=name)
            member_dir = PurePosixPath(member).parent
            cands = [images]
            if annotations.is_dir():
                json_dir = annotations / member_dir
                cands += [json_dir, json_dir.parent]
            path, exists = remap_file_name(str(rec["file_name"]), candidates=cands)
            if check_images and not exists:
                raise AnnotationError(name, f"referenced image {rec['file_name']!r} not found (looked for {path})")
        except AnnotationError as exc:
            if not skip_bad:
                raise
            result.skipped.append((exc.path, exc.problem))
            continue
        stem = PurePosixPath(member).stem
        locate_record(rec, path=path, available=exists, source=name, split=_split_from(str(rec["file_name"]), member),
                      group=_LIGHT_SUFFIX.sub("", stem) if "illumination" in rec or _LIGHT_SUFFIX.search(stem) else stem)
        label = path.parent.parent / "label" / path.name
        if label.exists():
            rec["label_file"] = str(label)
        result.records.append(rec)
    return result



def read_instance_mask(path: str | os.PathLike) -> np.ndarray:
    """Read a StrawDI ``label/N.png``: (H, W) int, 0 = background, k = berry k (grey level)."""
    import cv2

    mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if mask is None:
        raise ValueError(f"{path}: not a readable image")
    if mask.ndim == 3:
        mask = mask[..., 0]
    return mask.astype(np.int32)


def instances_from_mask(mask: np.ndarray) -> list[dict]:
    """Split a grey-level instance mask into berries.

    mask : (H, W) int, 0 = background. Returns one dict per grey level (ascending):
    ``instance`` (the level), ``bbox`` [x0, y0, x1, y1] pixels (x1, y1 exclusive),
    ``area`` (pixels), ``segmentation`` (flat polygons of the outer contours, >= 3 points).

    >>> m = np.zeros((10, 10), int); m[2:5, 3:7] = 4
    >>> d = instances_from_mask(m)[0]; d["instance"], d["bbox"], d["area"]
    (4, [3, 2, 7, 5], 12)
    """
    out = []
    for level in np.unique(mask):
        if level == 0:
            continue
        m = (mask == level).astype(np.uint8)
        ys, xs = np.nonzero(m)
        polys = mask_to_polygons(m)
        out.append({
            "instance": int(level),
            "bbox": [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1],
            "area": int(m.sum()),
            "segmentation": polys,
        })
    return out


