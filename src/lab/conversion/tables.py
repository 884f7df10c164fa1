"""The conversion report's tables, its metrics and its drawn examples."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .. import schema
from ..datasets import SPLITS
from ..io import read_rgb
from .coco import berry_box, box_holds_keypoints

__all__ = ["count_table", "visibility_table", "containment", "label_iou_summary", "label_iou_table",
           "label_disagreement_table", "stage_metrics", "draw_example"]

#: a berry under this many label-mask pixels counts as small in the polygon-vs-label IoU table
SMALL_BERRY_PX = 500


# ----------------------------------------------------------------------------- report tables

def count_table(metas: dict):
    """pandas DataFrame: berries per class, images and berries, per data set and split."""
    import pandas as pd

    rows = []
    for name, meta in metas.items():
        for split in (*SPLITS, "total"):
            s = meta["total"] if split == "total" else meta["splits"][split]
            rows.append({"dataset": name, "split": split, "images": s["images"], "berries": s["berries"],
                         **s["per_class"]})
    return pd.DataFrame(rows).set_index(["dataset", "split"])


def visibility_table(coco_or_records) -> "object":
    """pandas DataFrame: key-point visibility counts (v = 0, 1, 2) per key-point name.

    Accepts a COCO dict or a list of records/annotations carrying ``keypoints``.
    """
    import pandas as pd

    if isinstance(coco_or_records, dict):
        anns = coco_or_records["annotations"]
    else:
        anns = [a for r in coco_or_records for a in r.get("annotations", [r])]
    counts = np.zeros((len(schema.KEYPOINT_NAMES), 3), dtype=int)
    for a in anns:
        v = np.asarray(a["keypoints"], dtype=float)[2::3].astype(int)
        counts[np.arange(len(v)), v] += 1
    df = pd.DataFrame(counts, index=list(schema.KEYPOINT_NAMES),
                      columns=["v0 not annotated", "v1 occluded", "v2 visible"])
    df["annotated %"] = 100.0 * (df.iloc[:, 1] + df.iloc[:, 2]) / max(len(anns), 1)
    return df


def containment(records: list[dict], *, margin: float) -> dict:
    """Fraction of boxes holding all their annotated key-points: raw, grown, grown as Detectron-2 sees it."""
    n = raw = grown = d2 = 0
    for rec in records:
        for a in rec["annotations"]:
            g = berry_box(a, margin=margin, width=rec["width"], height=rec["height"])
            n += 1
            raw += box_holds_keypoints(a["bbox"], a["keypoints"])
            grown += box_holds_keypoints(g, a["keypoints"])
            d2 += box_holds_keypoints(g, a["keypoints"], shift=0.5)
    n_ = max(n, 1)
    return {"boxes": n, "before": raw / n_, "after": grown / n_, "after_d2": d2 / n_,
            "raw_d2": sum(box_holds_keypoints(a["bbox"], a["keypoints"], shift=0.5)
                          for r in records for a in r["annotations"]) / n_}


def label_iou_summary(records: list[dict], *, small_px: int = SMALL_BERRY_PX) -> dict:
    """Polygon-vs-label IoU of the berries that have a label mask (:func:`lab.datasets.attach_label_masks`).

    Returns ``berries`` (with a label mask), ``mean_iou``, ``median_iou``, ``min_iou``,
    ``small_berries`` (label area < ``small_px``) and ``mean_iou_small`` (NaN where none).

    >>> r = [{"annotations": [{"label_iou": 0.9, "mask_area": 900}, {"label_iou": 0.7, "mask_area": 300}, {}]}]
    >>> s = label_iou_summary(r); s["berries"], round(s["mean_iou"], 2), s["small_berries"], s["mean_iou_small"]
    (2, 0.8, 1, 0.7)
    """
    iou = np.array([a["label_iou"] for r in records for a in r["annotations"] if "label_iou" in a], float)
    area = np.array([a["mask_area"] for r in records for a in r["annotations"] if "label_iou" in a], float)
    small = iou[area < small_px]
    nan = float("nan")
    return {"berries": int(iou.size),
            "mean_iou": float(iou.mean()) if iou.size else nan,
            "median_iou": float(np.median(iou)) if iou.size else nan,
            "min_iou": float(iou.min()) if iou.size else nan,
            "small_berries": int(small.size),
            "mean_iou_small": float(small.mean()) if small.size else nan}


def label_iou_table(results: dict):
    """pandas DataFrame: :func:`label_iou_summary` per data set and split (rows with label masks only).

    results : :func:`convert_sources`' return value.
    """
    import pandas as pd

    rows = []
    for name, r in results.items():
        for split in SPLITS:
            s = label_iou_summary([rec for rec in r["loaded"].records if rec.get("split") == split])
            if s["berries"]:
                rows.append({"dataset": name, "split": split, **s})
    cols = ["dataset", "split", "berries", "mean_iou", "median_iou", "min_iou", "small_berries", "mean_iou_small"]
    return pd.DataFrame(rows, columns=cols).set_index(["dataset", "split"])


def label_disagreement_table(metas: dict):
    """pandas DataFrame, one row per berry whose label level disagreed with its JSON polygon
    (``meta["label_disagreements"]`` of :func:`lab.conversion.convert_dataset`): data set,
    ``<label file>:<level>``, IoU and what was done (polygon kept / dropped).

    >>> m = {"sdi": {"label_disagreements": {"count": 1, "action": "drop", "berries": [{"berry": "v/label/1.png:2", "iou": 0.2}]}}}
    >>> label_disagreement_table(m).to_dict("records")
    [{'dataset': 'sdi', 'berry': 'v/label/1.png:2', 'iou': 0.2, 'action': 'drop'}]
    """
    import pandas as pd

    rows = [{"dataset": name, **b, "action": meta["label_disagreements"]["action"]}
            for name, meta in metas.items() for b in meta.get("label_disagreements", {}).get("berries", [])]
    return pd.DataFrame(rows, columns=["dataset", "berry", "iou", "action"])


def stage_metrics(results: dict, *, margin: float, machine) -> dict:
    """The stage's ``reports/metrics/02_dataset_conversion.json``: per data set its counts per
    class and split, junk and bad files skipped, key-point containment (:func:`containment`),
    boxes clipped, images missing, label masks and the polygon-vs-label IoU per split
    (:func:`label_iou_summary`), the berries whose label disagreed with their polygon
    (``label_disagreements``: count; ``label_disagreement_action``; ``label_disagreement_berries``:
    ``"<file>:<level>"`` each) and the conversion time; ``machine`` recorded as given.

    results : :func:`convert_sources`' return value.
    """
    out = {"machine": machine}
    for name, r in results.items():
        meta, t = r["meta"], r["meta"]["total"]
        c = containment(r["loaded"].records, margin=margin)
        out[name] = {
            "images": t["images"], "berries": t["berries"], **{f"berries_{k}": v for k, v in t["per_class"].items()},
            **{f"images_{s}": meta["splits"][s]["images"] for s in SPLITS},
            **{f"berries_{s}": meta["splits"][s]["berries"] for s in SPLITS},
            "junk_skipped": meta["junk_skipped"], "bad_skipped": len(meta["bad_skipped"]),
            "label_disagreements": meta["label_disagreements"]["count"],
            "label_disagreement_action": meta["label_disagreements"]["action"],
            "label_disagreement_berries": [b["berry"] for b in meta["label_disagreements"]["berries"]],
            "boxes_holding_keypoints_before": float(c["before"]),
            "boxes_holding_keypoints_after": float(c["after"]),
            "boxes_holding_keypoints_d2": float(c["after_d2"]),
            "visible_keypoints_outside": t["visible_outside"],
            "boxes_clipped": t["boxes_clipped"],
            # berries of no class (a split of label PNGs without key-point JSONs): no class was invented
            "berries_class_unknown": t.get("class_unknown", 0),
            "label_only_splits": [s for s in SPLITS if meta.get("label_only_splits", {}).get(s)],
            "missing_images": meta["missing_images"],
            **{f"images_available_{s}": meta["images_available_splits"][s] for s in SPLITS},
            **{f"label_masks_{s}": meta["label_masks"][s] for s in SPLITS},
            **{f"label_iou_{s}": {k: v for k, v in label_iou_summary(
                [rec for rec in r["loaded"].records if rec.get("split") == s]).items()}
               for s in SPLITS if meta["label_masks"][s]},
            "seconds": float(r["seconds"]),
            "seconds_per_1000_berries": float(1000 * r["seconds"] / max(t["berries"], 1)),
        }
    return out


def draw_example(ax, coco: dict, image_id: int, *, root: str | os.PathLike | None = None, image=None):
    """Show one COCO image with its annotations drawn by :func:`lab.draw.draw_instances` on ``ax``.

    The picture is read from ``root / file_name`` (RGB; ``root``: the file's image root,
    :func:`lab.datasets.coco_image_root`; default: the project root) when it exists, else a
    grey canvas of the image size is shown (annotations without images).
    """
    from ..config import project_root
    from ..datasets import resolve_image
    from ..draw import coco_instances, draw_instances

    img = next(i for i in coco["images"] if i["id"] == image_id)
    if image is None:
        path = resolve_image(img, image_root=root or project_root())
        if path.exists():
            image = read_rgb(path)
        else:
            image = np.full((img["height"], img["width"], 3), 200, np.uint8)
    anns = [a for a in coco["annotations"] if a["image_id"] == image_id]
    ax.imshow(draw_instances(image, coco_instances(anns), thickness=1))
    ax.set_title(Path(img["file_name"]).name, fontsize=8)
    ax.axis("off")
    return ax
