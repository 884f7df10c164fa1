"""The StrawDI layout (imanlab key-point JSONs, ``<split>/img``, ``<split>/label``) and the
semi-synthetic Dataset-2 (``img/<id>_<light>.png`` + ``json/``), which is read the same way."""

from __future__ import annotations

import os
from pathlib import Path, PurePosixPath

import numpy as np

from ..masks import mask_to_polygons
from .archive import iter_annotation_files
from .records import (LIGHT_SUFFIX, SPLITS, AnnotationError, LoadResult, parse_json, parse_record, split_from,
                      candidate_paths, locate_record, remap_file_name, validate_record)

__all__ = ["SDI_TEST_COUNTS", "SDI_TEST_SHA256", "LABEL_DISAGREEMENT_ACTIONS", "is_published_test_zip", "load_sdi", "load_sdi_root", "sdi_root_splits", "attach_label_masks",
           "load_label_only", "SDI_KEYPOINTS_SOURCE",
           "read_instance_mask", "instances_from_mask"]

#: what the published StrawDI_Db1 test-split key-point file (imanlab ``test.zip``, see
#: ``data/raw/sdi_keypoints/README.md``) holds: the stages check they read all of it
SDI_TEST_COUNTS = {"images": 200, "berries": 1132, "pluckable": 152, "unpluckable": 980}
#: SHA-256 of that published ``test.zip`` (:func:`is_published_test_zip`)
SDI_TEST_SHA256 = "be8ffd5b78317b2a839136f706b02b12ab3534d2df6a3327a9acf14588765e96"
#: what :func:`attach_label_masks` does with a berry whose label level disagrees with its JSON polygon
#: (``convert.label_disagreement``): keep the polygon as its mask, drop the berry, or stop (an error)
LABEL_DISAGREEMENT_ACTIONS = ("polygon", "drop", "error")


def is_published_test_zip(path: str | os.PathLike) -> bool:
    """True when ``path`` is the imanlab ``test.zip`` byte for byte (:data:`SDI_TEST_SHA256`), so
    that :data:`SDI_TEST_COUNTS` must hold for it."""
    import hashlib

    path = Path(path)
    return path.is_file() and hashlib.sha256(path.read_bytes()).hexdigest() == SDI_TEST_SHA256


def load_sdi(
    annotations: str | os.PathLike,
    *,
    images: str | os.PathLike | None = None,
    skip_bad: bool = False,
    check_images: bool | None = None,
    label_min_iou: float | None = None,
    label_disagreement: str = "error",
    as_stored: bool = False,
) -> LoadResult:
    """Read StrawDI-layout annotations (a ``.zip``, a folder of JSONs, or a data-set root).

    ``annotations`` may be the imanlab ``test.zip``, a folder of ``*.json`` (searched
    recursively), or a data-set root holding ``json/`` or ``<split>/json/`` (then only
    those are read: a root's ``index.json`` is no annotation). ``images``:
    the local image root (StrawDI_Db1 root or the Dataset-2 root); default: the
    annotations folder (or its parent when it is a ``json`` folder). With
    ``check_images`` (default: True when ``images`` is given) a referenced image that
    does not exist is an error naming every path tried; without, it is counted in
    :attr:`LoadResult.missing_images`. ``split`` comes from a ``train``/``val``/``test``
    folder in the image or annotation path.

    Label-mask truth: where a StrawDI instance mask ``<split>/label/N.png`` sits next to the
    image, each annotation k (0-based) takes grey level k + 1 of it as its mask
    (:func:`attach_label_masks`: ``mask_rle``, ``label_iou``, holes kept); a level missing,
    an extra level or a wrong size is an :class:`AnnotationError` naming the label file (or the
    file is skipped with ``skip_bad``); a level whose IoU with its JSON polygon is below
    ``label_min_iou`` is handled by ``label_disagreement`` (:data:`LABEL_DISAGREEMENT_ACTIONS`:
    ``polygon`` keeps the berry with its polygon, ``drop`` leaves it out, both listed in
    :attr:`LoadResult.label_disagreements`; ``error`` is an AnnotationError as for a broken file).
    ``label_min_iou`` None: the label masks are not read (``label_file`` is still recorded).

    ``as_stored``: each record is the file's dataset dict exactly as stored, after validation
    (not normalised, no image lookup, no label masks), in member order; the Dataset-2
    renderer reads its layouts so.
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
            if as_stored:
                result.records.append(parse_record(name, raw))
                continue
            rec = validate_record(parse_json(name, raw), name=name)
            member_dir = PurePosixPath(member).parent
            cands = [images]
            if annotations.is_dir():
                json_dir = annotations / member_dir
                cands += [json_dir, json_dir.parent]
            path, exists = remap_file_name(str(rec["file_name"]), candidates=cands)
            if check_images and not exists:
                tried = ", ".join(str(p) for p in candidate_paths(str(rec["file_name"]), candidates=cands))
                raise AnnotationError(name, f"referenced image {rec['file_name']!r} not found (looked for {tried})")
            label = path.parent.parent / "label" / path.name
            if label.exists() and label_min_iou is not None:
                attach_label_masks(rec, label, min_iou=label_min_iou, on_disagreement=label_disagreement)
        except AnnotationError as exc:
            if not skip_bad:
                raise
            result.skipped.append((exc.path, exc.problem))
            continue
        if not exists:
            result.missing_images.append(name)
        stem = PurePosixPath(member).stem
        locate_record(rec, path=path, available=exists, source=name, split=split_from(str(rec["file_name"]), member),
                      group=LIGHT_SUFFIX.sub("", stem) if "illumination" in rec or LIGHT_SUFFIX.search(stem) else stem)
        if label.exists():
            rec["label_file"] = str(label)
        result.label_disagreements += rec.pop("label_disagreements", [])
        result.records.append(rec)
    return result


def attach_label_masks(rec: dict, label_file: str | os.PathLike, *, min_iou: float,
                       on_disagreement: str = "error") -> dict:
    """Give every annotation of ``rec`` its StrawDI label-mask instance, in place.

    Level k + 1 of ``label_file`` (:func:`read_instance_mask`) is annotation k (the imanlab
    JSONs list the berries in label order). Each annotation gets ``mask_rle`` (compressed
    COCO RLE of the level, counts as str, holes kept), ``mask_area`` (pixels),
    ``mask_bbox`` [x0, y0, x1, y1] (x1, y1 exclusive) and ``label_iou`` (IoU of its JSON
    polygons, as pycocotools rasterises them, with the level). Raises
    :class:`AnnotationError` naming ``label_file`` for a size that differs from the record or
    a level count that differs from the annotations (a broken file).

    A level whose IoU is below ``min_iou`` (label and JSON disagree: 4 of the 300 published val
    and test pictures, IoU 0.23-0.30) follows ``on_disagreement``: ``polygon`` keeps the
    annotation with its JSON polygons as the mask (no ``mask_rle``; its ``label_fallback`` says
    so), ``drop`` removes the annotation, ``error`` raises. Each one kept or dropped is listed in
    ``rec["label_disagreements"]`` ({"file", "level", "annotation", "iou", "action"}), which
    :func:`load_sdi` moves to :attr:`LoadResult.label_disagreements`.
    """
    from ..masks import mask_iou, to_rle

    if on_disagreement not in LABEL_DISAGREEMENT_ACTIONS:
        raise ValueError(f"on_disagreement must be one of {', '.join(LABEL_DISAGREEMENT_ACTIONS)}, "
                         f"got {on_disagreement!r}")
    mask = read_instance_mask(label_file)
    h, w = int(rec["height"]), int(rec["width"])
    if mask.shape != (h, w):
        raise AnnotationError(label_file, f"label size {mask.shape[1]}x{mask.shape[0]} differs from the "
                                          f"annotation's {w}x{h}")
    levels = sorted(int(v) for v in np.unique(mask) if v)
    n = len(rec["annotations"])
    if levels != list(range(1, n + 1)):
        raise AnnotationError(label_file, f"grey levels {levels} do not match the {n} annotations "
                                          f"(expected levels 1..{n}, level k = annotation k - 1)")
    kept, disagreements = [], []
    for k, ann in enumerate(rec["annotations"]):
        m = mask == k + 1
        rle = to_rle(m, h, w)
        iou = float(mask_iou([ann["segmentation"]], [rle], h, w)[0, 0])
        if iou < min_iou:
            if on_disagreement == "error":
                raise AnnotationError(label_file, f"level {k + 1} overlaps annotation {k}'s polygon with IoU "
                                                  f"{iou:.2f} < {min_iou} (label and JSON disagree; "
                                                  f"convert.label_disagreement: polygon or drop keeps going)")
            disagreements.append({"file": str(label_file), "level": k + 1, "annotation": k, "iou": iou,
                                  "action": on_disagreement})
            if on_disagreement == "polygon":
                ann["label_fallback"] = "polygon"
                kept.append(ann)
            continue
        kept.append(ann)
        ys, xs = np.nonzero(m)
        ann["mask_rle"] = {"size": [h, w], "counts": rle["counts"].decode("ascii")}
        ann["mask_area"] = int(m.sum())
        ann["mask_bbox"] = [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]
        ann["label_iou"] = iou
    rec["annotations"] = kept
    if disagreements:
        rec["label_disagreements"] = disagreements
    return rec


#: where P1 publishes the StrawDI key-point JSONs (classes and key-points; see data/raw/sdi_keypoints/README.md)
SDI_KEYPOINTS_SOURCE = ("the imanlab/strawberry-pp-w-r-dataset repository, annotations/SDI_annotations/<split>.zip "
                        "(data/raw/sdi_keypoints/README.md)")


def sdi_root_splits(root: str | os.PathLike) -> dict[str, dict]:
    """The splits of a real StrawDI_Db1 root, found from the root alone.

    For each of ``train``, ``val``, ``test``: annotations in ``<root>/<split>/json/`` or the
    imanlab ``<root>/<split>.zip`` (None when absent: StrawDI_Db1 as downloaded has only
    ``img/`` and ``label/``); pictures in ``<root>/<split>/img/`` and label masks in
    ``<root>/<split>/label/`` (None when absent). Returns ``{split: {"annotations", "images",
    "labels"}}`` for the splits with annotations or with both pictures and label masks.
    FileNotFoundError naming the root when it is missing or holds no split, and naming the
    missing files (and where P1 publishes the key-point JSONs) for a split folder that has
    neither JSONs nor label PNGs.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: StrawDI root not found (convert.sdi_root)")
    out = {}
    for split in SPLITS:
        ann = root / split / "json"
        ann = ann if ann.is_dir() else root / f"{split}.zip"
        img, lab = root / split / "img", root / split / "label"
        img, lab = (img if img.is_dir() else None), (lab if lab.is_dir() else None)
        if not ann.exists():
            if img is None and lab is None:
                continue
            if lab is None:
                raise FileNotFoundError(
                    f"{root / split}: neither key-point JSONs ({root / split / 'json'}/ or {root / f'{split}.zip'}) "
                    f"nor label PNGs ({root / split / 'label'}/) for the pictures in {img}: no truth to convert. "
                    f"The label PNGs come with StrawDI_Db1; P1 publishes the key-point JSONs in {SDI_KEYPOINTS_SOURCE}")
            ann = None
        out[split] = {"annotations": ann, "images": img, "labels": lab}
    if not out:
        raise FileNotFoundError(f"{root}: no StrawDI split found (looked for <split>/json/, <split>.zip and "
                                f"<split>/img/ + <split>/label/, split in {', '.join(SPLITS)})")
    return out


def load_label_only(split_dir: str | os.PathLike, *, split: str | None = None) -> LoadResult:
    """The records of a StrawDI split folder with pictures and label PNGs but no key-point JSONs.

    Every ``img/N.png`` needs its ``label/N.png`` (an :class:`AnnotationError` naming the missing
    one). Each grey level k > 0 is one berry (:func:`instances_from_mask`): its mask as truth
    (``mask_rle``, holes kept; ``mask_area``, ``mask_bbox``), box the mask's box, polygons its outer
    contours. What only the JSONs hold is not invented: key-points all zero (v = 0, so COCO's
    ``num_keypoints`` is 0 and key-point scores have no truth to count), and **no class**: the label
    PNGs do not say whether a berry is pluckable, and a class guessed from its colour would be scored
    as truth. Each berry gets ``category_id`` ``len(CLASSES)`` (:data:`lab.schema.UNKNOWN_CLASS`,
    COCO id 3, outside the classes) and ``class_unknown`` true: class-wise scores refuse such a split
    rather than miscount it. Records are in natural order of N, ``split`` set, ``label_only`` true.
    """
    import re

    from .. import schema
    from ..masks import to_rle

    split_dir = Path(split_dir)
    result = LoadResult()
    pics = sorted((split_dir / "img").glob("*.png"),
                  key=lambda p: tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.stem)))
    for pic in pics:
        label = split_dir / "label" / pic.name
        if not label.is_file():
            raise AnnotationError(label, f"label PNG missing for {pic} (a split without key-point JSONs takes "
                                         f"its truth from the label PNGs; P1 publishes the JSONs in "
                                         f"{SDI_KEYPOINTS_SOURCE})")
        mask = read_instance_mask(label)
        h, w = mask.shape
        anns = []
        for inst in instances_from_mask(mask):
            m = mask == inst["instance"]
            rle = to_rle(m, h, w)
            x0, y0, x1, y1 = inst["bbox"]
            anns.append({"bbox": [float(v) for v in inst["bbox"]], "bbox_mode": 0,
                         "segmentation": inst["segmentation"] or [[x0, y0, x1, y0, x1, y1, x0, y1]],
                         "category_id": len(schema.CLASSES), "class_unknown": True,
                         "keypoints": [0.0] * (3 * len(schema.KEYPOINT_NAMES)),
                         "mask_rle": {"size": [h, w], "counts": rle["counts"].decode("ascii")},
                         "mask_area": int(m.sum()), "mask_bbox": [x0, y0, x1, y1], "label_level": inst["instance"]})
        rec = {"file_name": str(pic), "height": int(h), "width": int(w), "annotations": anns, "label_only": True,
               "label_file": str(label)}
        locate_record(rec, path=pic, available=True, source=str(label), split=split or split_from(str(pic)),
                      group=pic.stem)
        result.records.append(rec)
    return result


def load_sdi_root(root: str | os.PathLike, *, skip_bad: bool = False, label_min_iou: float,
                  label_disagreement: str = "error") -> LoadResult:
    """Every split of a real StrawDI root (:func:`sdi_root_splits`) through :func:`load_sdi`.

    A split with an ``img/`` folder checks that every picture exists (a missing one is an
    error); a split without pictures is read as annotations only (each record's
    ``image_available`` false, counted in ``missing_images``). Label masks give the truth where
    they exist (:func:`attach_label_masks`; a level that disagrees with its polygon follows
    ``label_disagreement``). A split with pictures and label PNGs but no JSONs is read by
    :func:`load_label_only` (masks and boxes from the labels; no key-points, no class). Records
    carry their split folder as ``split``.
    """
    root = Path(root)
    result = LoadResult()
    for split, where in sdi_root_splits(root).items():
        if where["annotations"] is None:
            part = load_label_only(root / split, split=split)
        else:
            part = load_sdi(where["annotations"], images=root, skip_bad=skip_bad,
                            check_images=where["images"] is not None, label_min_iou=label_min_iou,
                            label_disagreement=label_disagreement)
        for rec in part.records:
            rec["split"] = split
        result.records += part.records
        result.junk += part.junk
        result.skipped += part.skipped
        result.missing_images += part.missing_images
        result.label_disagreements += part.label_disagreements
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


