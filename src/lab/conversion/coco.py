"""Records of :mod:`lab.datasets` -> COCO key-point JSON: boxes grown to their key-points,
seeded splits by picture, one atomic folder per data set (see :mod:`lab.conversion`)."""

from __future__ import annotations

import os
import time
import warnings
from collections import Counter
from pathlib import Path

import numpy as np

from .. import schema
from ..datasets import SPLITS, LoadResult, load_dataset
from ..io import atomic_dir, write_json

#: keys of a record / annotation copied into the COCO entries when present
_IMAGE_PATH_KEYS = ("source", "depth_file", "label_file", "truth_file", "bgremoved_file", "pc_file")
_IMAGE_KEYS = ("original_file_name", "group", "illumination", "image_available", "label_only")
_ANN_KEYS = ("berry_id", "weight_g", "label_iou", "label_fallback", "class_unknown")


__all__ = ["LabelDisagreementWarning", "grow_box", "clip_box", "berry_box", "box_holds_keypoints", "polygon_area",
           "assign_splits", "records_to_coco", "coco_summary", "label_disagreements", "convert_dataset", "output_problems",
           "convert_sources"]


class LabelDisagreementWarning(UserWarning):
    """Berries whose StrawDI label level disagrees with their JSON polygon were kept as the polygon
    or dropped (``convert.label_disagreement``); the conversion's meta, metrics and report list them."""


# ----------------------------------------------------------------------------- geometry

def _annotated(keypoints) -> np.ndarray:
    """(K, 2) x, y pixels of the annotated (v > 0) key-points of a 15-number list."""
    kp = np.asarray(keypoints, dtype=float).reshape(-1, 3)
    return kp[kp[:, 2] > 0, :2]


def grow_box(box, keypoints, *, margin: float, width: float | None = None,
             height: float | None = None) -> list[float]:
    """Grow an XYXY box so that it holds every annotated key-point with ``margin``.

    box : [x0, y0, x1, y1] pixels; keypoints : 15 numbers (x, y, v); the grown box
    holds ``[k - margin, k + margin]`` for every key-point with v > 0, clipped to the
    image (``width``, ``height``) but never smaller than ``box``.

    >>> grow_box([10, 10, 20, 20], [25, 15, 2] + [0] * 12, margin=1)
    [10.0, 10.0, 26.0, 20.0]
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    pts = _annotated(keypoints)
    if len(pts):
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        lo = np.maximum(lo, 0.0)
        if width is not None:
            hi[0] = min(hi[0], float(width))
        if height is not None:
            hi[1] = min(hi[1], float(height))
        x0, y0 = min(x0, lo[0]), min(y0, lo[1])
        x1, y1 = max(x1, hi[0]), max(y1, hi[1])
    return [float(x0), float(y0), float(x1), float(y1)]


def clip_box(box, *, width: float, height: float) -> list[float]:
    """An XYXY box clipped to the image ``[0, width] x [0, height]`` (StrawDI boxes start at -1).

    >>> clip_box([-1.0, 5, 70, 30], width=64, height=48)
    [0.0, 5.0, 64.0, 30.0]
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = float(width), float(height)
    return [min(max(x0, 0.0), w), min(max(y0, 0.0), h), min(max(x1, 0.0), w), min(max(y1, 0.0), h)]


def berry_box(ann: dict, *, margin: float, width: float, height: float) -> list[float]:
    """The XYXY box a record's annotation gets in the COCO output: its label mask's box
    (``mask_bbox``) where it has one, else its source box, clipped to the image, grown to its
    key-points (:func:`grow_box`) and clipped again.

    >>> berry_box({"bbox": [-1, 4, 9, 9], "keypoints": [4, 1, 2] + [0] * 12}, margin=1, width=20, height=20)
    [0.0, 0.0, 9.0, 9.0]
    """
    base = clip_box(ann.get("mask_bbox", ann["bbox"]), width=width, height=height)
    return clip_box(grow_box(base, ann["keypoints"], margin=margin, width=width, height=height),
                    width=width, height=height)


def box_holds_keypoints(box, keypoints, *, shift: float = 0.0, visible_only: bool = False) -> bool:
    """True when every annotated key-point (+ ``shift`` px) lies inside the XYXY box (edges included).

    ``visible_only``: only v = 2 counts. ``shift=0.5`` checks what Detectron-2 sees.

    >>> box_holds_keypoints([0, 0, 10, 10], [10, 5, 2] + [0] * 12), box_holds_keypoints([0, 0, 10, 10], [10, 5, 2] + [0] * 12, shift=0.5)
    (True, False)
    """
    kp = np.asarray(keypoints, dtype=float).reshape(-1, 3)
    kp = kp[kp[:, 2] == 2] if visible_only else kp[kp[:, 2] > 0]
    if not len(kp):
        return True
    x, y = kp[:, 0] + shift, kp[:, 1] + shift
    x0, y0, x1, y1 = box
    return bool(np.all((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)))


def polygon_area(polygons, *, height: int, width: int) -> float:
    """Area in pixels of the union of flat polygons, rasterised by pycocotools.

    >>> polygon_area([[0, 0, 10, 0, 10, 10, 0, 10]], height=20, width=20)
    100.0
    """
    from pycocotools import mask as mask_util

    from ..masks import to_rle

    return float(mask_util.area(to_rle(polygons, int(height), int(width))))


# ----------------------------------------------------------------------------- splits

def assign_splits(records: list[dict], *, fractions: dict, seed: int) -> list[str]:
    """One split name per record: its own ``split`` (a StrawDI split folder) where set,
    else a seeded draw by ``group`` (all lights of one picture share a split).

    fractions : {"train": f, "val": f, "test": f} (normalised); each split with a
    positive fraction gets at least one group when there are enough groups.
    """
    fr = np.array([float(fractions.get(s, 0.0)) for s in SPLITS])
    if fr.sum() <= 0 or np.any(fr < 0):
        raise ValueError(f"split fractions must be >= 0 and not all zero, got {fractions}")
    fr = fr / fr.sum()
    free = sorted({str(r.get("group", i)) for i, r in enumerate(records) if not r.get("split")})
    order = np.random.default_rng(seed).permutation(len(free))
    counts = np.floor(fr * len(free)).astype(int)
    for i in np.argsort(-(fr * len(free) - counts))[: len(free) - counts.sum()]:
        counts[i] += 1
    for i in range(len(SPLITS)):  # no empty split while another has spare groups
        if fr[i] > 0 and counts[i] == 0 and counts.max() > 1:
            counts[int(np.argmax(counts))] -= 1
            counts[i] += 1
    bounds = np.cumsum(counts)
    group_split = {}
    for rank, gi in enumerate(order):
        group_split[free[gi]] = SPLITS[int(np.searchsorted(bounds, rank, side="right"))]
    return [r["split"] if r.get("split") else group_split[str(r.get("group", i))] for i, r in enumerate(records)]


# ----------------------------------------------------------------------------- COCO

def _rel(path: str | os.PathLike, root: Path | None) -> str:
    """``path`` relative to ``root`` (posix); absolute when ``root`` is None or ``path`` lies outside it."""
    p = Path(path)
    if not p.is_absolute():
        p = Path.cwd() / p
    rel = None if root is None else Path(os.path.relpath(p, Path(root).absolute())).as_posix()
    return Path(os.path.normpath(p)).as_posix() if rel is None or rel.startswith("../") else rel


def image_root_entry(root: str | os.PathLike, *, out_file: str | os.PathLike | None = None) -> str:
    """``info.image_root`` of a COCO file: ``root`` relative to the folder of ``out_file``
    (absolute when ``out_file`` is None).

    >>> image_root_entry("/data/pics", out_file="/data/coco/d/train.json")
    '../../pics'
    """
    root = Path(os.path.abspath(root))
    if out_file is None:
        return root.as_posix()
    return Path(os.path.relpath(root, Path(os.path.abspath(out_file)).parent)).as_posix()


def records_to_coco(records: list[dict], *, margin: float, root: str | os.PathLike | None = None,
                    first_image_id: int = 1, first_ann_id: int = 1, info: dict | None = None,
                    out_file: str | os.PathLike | None = None, absolute: bool = False) -> dict:
    """COCO key-point dict of ``records`` (dataset dicts from :mod:`lab.datasets`).

    Image ids count from ``first_image_id`` in record order (the source ``image_id`` is
    kept as ``source_image_id``, the record's ``split`` as ``split``); ``file_name`` and
    side files relative to the image ``root`` (default: the project root), absolute for a
    file outside it or with ``absolute``; ``info.image_root`` records that root (relative to the folder of
    ``out_file``, the file the dict will be written to, else absolute). Boxes XYWH: the
    label mask's box where the record has label masks, else the source box, grown by
    :func:`grow_box` and clipped to the image (:func:`clip_box`); ``bbox_raw`` keeps the
    source XYXY box. Segmentation: the label mask as compressed RLE (``mask_rle``), else
    the polygons; ``area`` from it.

    Berries of no class (``class_unknown``: a StrawDI split with label PNGs and no key-point JSONs,
    :func:`lab.datasets.sdi.load_label_only`) keep their mask and box under the category
    :data:`lab.schema.UNKNOWN_CLASS` (id 3), added to ``categories`` only then, with ``class_unknown``
    true and no key-points (``num_keypoints`` 0): the class is not invented.
    """
    from ..config import project_root

    root = Path(root) if root else project_root()
    rel_root = None if absolute else root
    images, anns = [], []
    ann_id = first_ann_id
    for k, rec in enumerate(records):
        img_id = first_image_id + k
        h, w = int(rec["height"]), int(rec["width"])
        img = {"id": img_id, "file_name": _rel(rec["file_name"], rel_root), "height": h, "width": w}
        if "image_id" in rec:
            img["source_image_id"] = rec["image_id"]
        if rec.get("split"):
            img["split"] = rec["split"]
        for key in _IMAGE_PATH_KEYS:
            if key in rec:
                src = str(rec[key])
                if ".zip:" in src:  # an archive member: "<zip>:<member>"
                    zpath, member = src.split(".zip:", 1)
                    img[key] = f"{_rel(zpath + '.zip', rel_root)}:{member}"
                else:
                    img[key] = _rel(src, rel_root)
        for key in _IMAGE_KEYS:
            if key in rec:
                img[key] = rec[key]
        images.append(img)
        for a in rec["annotations"]:
            x0, y0, x1, y1 = berry_box(a, margin=margin, width=w, height=h)
            kp = [float(v) for v in a["keypoints"]]
            seg = a.get("mask_rle", a["segmentation"])
            entry = {
                "id": ann_id,
                "image_id": img_id,
                "category_id": int(a["category_id"]) + 1,
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "bbox_raw": [float(v) for v in a["bbox"]],
                "area": float(a["mask_area"]) if "mask_rle" in a else polygon_area(seg, height=h, width=w),
                "segmentation": seg,
                "iscrowd": 0,
                "keypoints": kp,
                "num_keypoints": int(sum(v > 0 for v in kp[2::3])),
            }
            for key in _ANN_KEYS:
                if key in a:
                    entry[key] = a[key]
            anns.append(entry)
            ann_id += 1
    splits = sorted({i["split"] for i in images if "split" in i})
    return {
        "info": dict(info or {}, description="strawberry-lab COCO key-points", version="1.0",
                     image_root=image_root_entry(root, out_file=None if absolute else out_file),
                     **({"splits": splits} if splits and "split" not in (info or {}) else {})),
        "images": images,
        "annotations": anns,
        "categories": schema.coco_categories() + ([schema.coco_unknown_category()]
                                                   if any(a.get("class_unknown") for a in anns) else []),
    }


def _outside(box, size) -> bool:
    return box is not None and (min(box[0], box[1]) < 0 or box[2] > size[0] or box[3] > size[1])


def coco_summary(coco: dict) -> dict:
    """Counts of a COCO dict: images, berries, berries per class name, key-point containment.

    ``keypoints_inside``: fraction of boxes holding all annotated key-points (also
    after Detectron-2's +0.5 px shift: ``keypoints_inside_d2``); ``raw_keypoints_inside``
    the same for the source boxes; ``visible_outside``: visible key-points outside;
    ``label_masks``: berries whose mask is a label-mask RLE; ``boxes_clipped``: source boxes
    reaching outside the image (clipped in the output); ``class_unknown``: berries of no class
    (label PNGs without JSONs), counted in no ``per_class`` entry.
    """
    names = {c["id"]: c["name"] for c in coco["categories"]}
    sizes = {i["id"]: (i["width"], i["height"]) for i in coco["images"]}
    per_class = Counter(names[a["category_id"]] for a in coco["annotations"])
    inside = inside_d2 = raw_inside = vis_out = 0
    for a in coco["annotations"]:
        x, y, bw, bh = a["bbox"]
        box = [x, y, x + bw, y + bh]
        inside += box_holds_keypoints(box, a["keypoints"])
        inside_d2 += box_holds_keypoints(box, a["keypoints"], shift=0.5)
        raw_inside += box_holds_keypoints(a.get("bbox_raw", box), a["keypoints"])
        kp = np.asarray(a["keypoints"]).reshape(-1, 3)
        for px, py, v in kp:
            if v == 2 and not (box[0] <= px <= box[2] and box[1] <= py <= box[3]):
                vis_out += 1
    n = len(coco["annotations"])
    frac = (lambda c: c / n) if n else (lambda c: 1.0)
    return {
        "images": len(coco["images"]),
        "berries": n,
        "per_class": {name: int(per_class.get(name, 0)) for name in schema.CLASSES},
        "keypoints_inside": frac(inside),
        "keypoints_inside_d2": frac(inside_d2),
        "raw_keypoints_inside": frac(raw_inside),
        "visible_outside": int(vis_out),
        "label_masks": int(sum(isinstance(a["segmentation"], dict) for a in coco["annotations"])),
        "boxes_clipped": int(sum(_outside(a.get("bbox_raw"), sizes[a["image_id"]]) for a in coco["annotations"])),
        "class_unknown": int(per_class.get(schema.UNKNOWN_CLASS, 0)),
    }


def label_disagreements(loaded: LoadResult, *, root: str | os.PathLike | None = None) -> dict:
    """``meta.json``'s ``label_disagreements`` of one data set: ``count``, the ``action`` taken
    (None when there were none) and ``berries``, one ``"<label file>:<level>"`` each (the file
    relative to ``root``, default the project root, as the COCO files write paths), with its IoU.

    >>> r = LoadResult(label_disagreements=[{"file": "/d/val/label/7.png", "level": 2, "annotation": 1,
    ...                                      "iou": 0.25, "action": "polygon"}])
    >>> label_disagreements(r, root="/d")
    {'count': 1, 'action': 'polygon', 'berries': [{'berry': 'val/label/7.png:2', 'iou': 0.25}]}
    """
    from ..config import project_root

    base = Path(root) if root else project_root()
    rows = loaded.label_disagreements
    return {"count": len(rows), "action": rows[0]["action"] if rows else None,
            "berries": [{"berry": f"{_rel(d['file'], base)}:{d['level']}", "iou": round(float(d["iou"]), 4)}
                        for d in rows]}


def convert_dataset(name: str, loaded: LoadResult, *, out_dir: str | os.PathLike, fractions: dict, seed: int,
                    margin: float, root: str | os.PathLike | None = None,
                    source: str | None = None) -> dict:
    """Write ``<out_dir>/<name>/{train,val,test}.json`` and ``meta.json``; return the meta dict.

    All four files appear together or not at all (one atomic folder swap). Image and
    annotation ids are unique across the splits of one data set.
    """
    splits = assign_splits(loaded.records, fractions=fractions, seed=seed)
    cocos, img0, ann0 = {}, 1, 1
    for split in SPLITS:
        recs = [r for r, s in zip(loaded.records, splits) if s == split]
        cocos[split] = records_to_coco(recs, root=root, margin=margin, first_image_id=img0, first_ann_id=ann0,
                                       info={"dataset": name, "split": split},
                                       out_file=Path(out_dir) / name / f"{split}.json")
        img0 += len(cocos[split]["images"])
        ann0 += len(cocos[split]["annotations"])
    available = bool(loaded.records) and all(r.get("image_available", True) for r in loaded.records)
    split_recs = {sp: [r for r, s in zip(loaded.records, splits) if s == sp] for sp in SPLITS}
    meta = {
        "dataset": name,
        "source": source,
        "images_available": available,
        "images_available_splits": {sp: bool(rs) and all(r.get("image_available", True) for r in rs)
                                    for sp, rs in split_recs.items()},
        "missing_images": len(loaded.missing_images),
        "label_masks": {sp: sum("mask_rle" in a for r in rs for a in r["annotations"]) for sp, rs in split_recs.items()},
        "categories": schema.coco_categories() + ([schema.coco_unknown_category()] if any(
            a.get("class_unknown") for r in loaded.records for a in r["annotations"]) else []),
        # splits read from label PNGs without key-point JSONs: masks and boxes only, no key-points, no class
        "label_only_splits": {sp: bool(rs) and all(r.get("label_only") for r in rs) for sp, rs in split_recs.items()},
        "thing_classes": list(schema.CLASSES),
        "keypoint_names": list(schema.KEYPOINT_NAMES),
        "skeleton": [list(s) for s in schema.SKELETON],
        "keypoint_flip_map": [list(p) for p in schema.KEYPOINT_FLIP_MAP],
        "keypoint_flip_indices": list(schema.KEYPOINT_FLIP_INDICES),
        "oks_sigmas": list(schema.OKS_SIGMAS),
        "box_margin_px": float(margin),
        "seed": int(seed),
        "split_fractions": {s: float(fractions.get(s, 0.0)) for s in SPLITS},
        "split_from_folders": bool(loaded.records) and all(r.get("split") for r in loaded.records),
        "junk_skipped": len(loaded.junk),
        "bad_skipped": [{"file": f, "problem": p} for f, p in loaded.skipped],
        "label_disagreements": label_disagreements(loaded, root=root),
        "splits": {s: coco_summary(c) for s, c in cocos.items()},
        "total": coco_summary({"images": [i for c in cocos.values() for i in c["images"]],
                               "annotations": [a for c in cocos.values() for a in c["annotations"]],
                               "categories": schema.coco_categories() + [schema.coco_unknown_category()]}),
    }
    target = Path(out_dir) / name
    with atomic_dir(target) as tmp:
        for split, coco in cocos.items():
            write_json(tmp / f"{split}.json", coco, indent=None)
        write_json(tmp / "meta.json", meta)
    return meta


def output_problems(out_dir: str | os.PathLike, name: str) -> list[str]:
    """What is wrong with the data set ``name`` that :func:`convert_dataset` wrote under ``out_dir``
    (empty: nothing): a split file or ``meta.json`` missing, no ``info.image_root``, a picture
    that does not resolve through it (in splits whose images are available), a box outside
    its image."""
    from ..datasets import coco_image_root, resolve_image
    from ..io import read_json

    folder = Path(out_dir) / name
    if not (folder / "meta.json").is_file():
        return [f"{folder / 'meta.json'}: missing"]
    meta, problems = read_json(folder / "meta.json"), []
    for split in SPLITS:
        js = folder / f"{split}.json"
        if not js.is_file():
            problems.append(f"{js}: missing")
            continue
        coco = read_json(js)
        if not coco.get("info", {}).get("image_root"):
            problems.append(f"{js}: no info.image_root")
            continue
        root = coco_image_root(js, coco)
        if meta["images_available_splits"][split]:
            problems += [f"{js}: image {i['file_name']} not found under {root}" for i in coco["images"]
                         if not resolve_image(i, image_root=root).is_file()]
        sizes = {i["id"]: (i["width"], i["height"]) for i in coco["images"]}
        for a in coco["annotations"]:
            x, y, w, h = a["bbox"]
            if x < 0 or y < 0 or x + w > sizes[a["image_id"]][0] or y + h > sizes[a["image_id"]][1]:
                problems.append(f"{js}: annotation {a['id']}: box {a['bbox']} outside its image")
    return problems


def convert_sources(sources: dict, *, out_dir: str | os.PathLike, fractions: dict, seed: int, margin: float,
                    skip_bad: bool, label_min_iou: float, label_disagreement: str = "error",
                    root: str | os.PathLike | None = None) -> dict:
    """Load and convert several data sets; return ``{name: {"meta", "loaded", "seconds"}}``.

    sources : ``{name: {"format": "sdi" | "sdi-root" | "dyson", "root": path, "images": path or None}}``.
    ``sdi-root``: a real StrawDI_Db1 root, every split found from it
    (:func:`lab.datasets.load_sdi_root`: pictures checked where a split has ``img/``, label
    masks as truth where it has ``label/``, IoU-checked against the JSON polygons with
    ``label_min_iou``; a berry below it follows ``label_disagreement``, ``polygon`` / ``drop``
    with a :class:`LabelDisagreementWarning` giving the count, listed in ``meta.json``'s
    ``label_disagreements``). ``sdi`` with ``images`` set: that folder must exist and every
    referenced image in it. A configured root or folder that does not exist is a
    FileNotFoundError naming it. ``seconds`` times loading + conversion + writing.
    """
    from ..datasets import load_sdi, load_sdi_root

    for name, src in sources.items():  # every configured folder first: fail before writing anything
        for key in ("root", "images"):
            if src.get(key) and not Path(src[key]).exists():
                raise FileNotFoundError(f"{src[key]}: {name} {key} not found (configured in params.yaml convert)")
    out = {}
    for name, src in sources.items():
        t0 = time.perf_counter()
        images = src.get("images")
        if src["format"] == "sdi-root":
            loaded = load_sdi_root(src["root"], skip_bad=skip_bad, label_min_iou=label_min_iou,
                                   label_disagreement=label_disagreement)
        elif src["format"] == "sdi":
            loaded = load_sdi(src["root"], images=images, skip_bad=skip_bad, label_min_iou=label_min_iou,
                              label_disagreement=label_disagreement)
        else:
            loaded = load_dataset(src["format"], src["root"], images=images, skip_bad=skip_bad)
        meta = convert_dataset(name, loaded, out_dir=out_dir, fractions=fractions, seed=seed, margin=margin,
                               root=root, source=str(src["root"]))
        dis = meta["label_disagreements"]
        if dis["count"]:
            shown = ", ".join(f"{b['berry']} (IoU {b['iou']:.2f})" for b in dis["berries"][:5])
            warnings.warn(f"{name}: {dis['count']} berries whose label level disagrees with its JSON polygon "
                          f"(IoU < {label_min_iou}): {'kept as the polygon' if dis['action'] == 'polygon' else 'dropped'}"
                          f" (convert.label_disagreement = {dis['action']}): {shown}"
                          f"{', ...' if dis['count'] > 5 else ''}", LabelDisagreementWarning, stacklevel=2)
        out[name] = {"meta": meta, "loaded": loaded, "seconds": time.perf_counter() - t0}
    return out
