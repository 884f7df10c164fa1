"""The domain gap: the statistics of field photos, measured on renders, beside the real figures.

:data:`REAL_STRAWDI_PHOTOS` holds the real-photo reference (the only copy in the lab) and
:data:`GAP_TARGETS` how close a render must come; :func:`picture_statistics` measures one
picture, :func:`domain_gap_table` pools pictures per light and compares.
"""

from __future__ import annotations

from typing import Iterable

import cv2
import numpy as np

from ...masks import segmentation_to_mask
from ...schema import CLASSES, class_index

__all__ = ["REAL_STRAWDI_PHOTOS", "GAP_TARGETS", "picture_statistics", "pool_statistics", "domain_gap_table",
           "realism_summary"]

#: statistics of real StrawDI_Db1 field photos, the reference the renders are held to.
#: Source: measured on 30 real StrawDI_Db1 test pictures, issue 14 (the first 30 ids in
#: sorted order of the renders; normal light). Luma: Rec.601, 0-255; saturation: HSV,
#: 0-255; berry RGB: pooled over the pixels inside the polygon masks of each class;
#: texture: variance of the 3x3 Laplacian of the luma.
REAL_STRAWDI_PHOTOS: dict = {
    "source": "measured on 30 real StrawDI_Db1 test pictures, issue 14",
    "n_pictures": 30,
    "luma": 115.0,
    "saturation": 59.0,
    "berry_rgb": {"pluckable": (223.0, 105.0, 72.0), "unpluckable": (189.0, 174.0, 73.0)},
    "laplacian_var": 2600.0,
}

#: issue 14's targets (normal light): relative tolerances on luma and saturation, the
#: largest Euclidean RGB distance of a class's mean berry colour, the least texture ratio
GAP_TARGETS: dict = {"luma_rel": 0.10, "saturation_rel": 0.15, "berry_rgb_distance": 25.0, "texture_ratio": 0.5}

_LUMA = np.array([0.299, 0.587, 0.114], np.float32)


def picture_statistics(image: np.ndarray, annotations: Iterable[dict], *, first_id: int) -> dict:
    """The domain-gap statistics of one (H, W, 3) uint8 RGB picture and its annotations.

    first_id : the id convention of the annotations' ``category_id``
    (:func:`lab.schema.class_index`): 0 for P1's published JSONs (the renderer's layouts), 1 for
    the COCO files the conversion writes. An id outside the classes is a ValueError naming it.

    Returns ``{"luma", "saturation", "laplacian_var", "rgb_sum": {class: [R, G, B]},
    "n_px": {class: n}}``: means over the picture, and per class the sums over the pixels
    inside the polygons (pooled by :func:`pool_statistics`).

    >>> img = np.zeros((4, 4, 3), np.uint8); img[..., 0] = 200
    >>> s = picture_statistics(img, [{"segmentation": [[0, 0, 2, 0, 2, 2, 0, 2]], "category_id": 1}], first_id=1)
    >>> round(s["luma"], 1), round(s["saturation"]), s["rgb_sum"]["pluckable"][0] / s["n_px"]["pluckable"]
    (59.8, 255, 200.0)
    """
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {image.shape} {image.dtype}")
    h, w = image.shape[:2]
    luma = image.astype(np.float32) @ _LUMA
    sat = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)[..., 1]
    rgb_sum = {c: [0.0, 0.0, 0.0] for c in CLASSES}
    n_px = {c: 0 for c in CLASSES}
    masks = {c: np.zeros((h, w), bool) for c in CLASSES}
    for a in annotations:
        masks[CLASSES[class_index(a["category_id"], first_id=first_id)]] |= segmentation_to_mask(a["segmentation"], h, w).astype(bool)
    for c, m in masks.items():
        n_px[c] = int(m.sum())
        rgb_sum[c] = image[m].astype(np.float64).sum(0).tolist() if n_px[c] else [0.0, 0.0, 0.0]
    return {
        "luma": float(luma.mean()),
        "saturation": float(sat.mean()),
        "laplacian_var": float(cv2.Laplacian(luma, cv2.CV_32F).var()),
        "rgb_sum": rgb_sum,
        "n_px": n_px,
    }


def pool_statistics(stats: Iterable[dict]) -> dict:
    """Pool :func:`picture_statistics` of several pictures: the mean of the per-picture means,
    the berry RGB over all the class's pixels. ``berry_rgb[class]`` is None without pixels."""
    stats = list(stats)
    if not stats:
        raise ValueError("no pictures to pool")
    out = {k: float(np.mean([s[k] for s in stats])) for k in ("luma", "saturation", "laplacian_var")}
    out["berry_rgb"] = {}
    for c in CLASSES:
        n = sum(s["n_px"][c] for s in stats)
        tot = np.sum([s["rgb_sum"][c] for s in stats], axis=0)
        out["berry_rgb"][c] = tuple(float(v) for v in tot / n) if n else None
    out["n_pictures"] = len(stats)
    return out


def domain_gap_table(pooled: dict[str, dict], *, reference: dict = REAL_STRAWDI_PHOTOS, targets: dict = GAP_TARGETS):
    """A DataFrame: one row per statistic, the real figure, each light's render, and for the
    first light (normal) the gap and whether issue 14's target is met.

    ``pooled`` : {light: :func:`pool_statistics`}, normal light first.
    """
    import pandas as pd

    lights = list(pooled)
    rows = []

    def fmt_rgb(v):
        return "—" if v is None else "(" + ", ".join(f"{x:.0f}" for x in v) + ")"

    for key, label, rel in (("luma", "mean luma", "luma_rel"), ("saturation", "mean saturation (HSV)", "saturation_rel")):
        real = reference[key]
        got = pooled[lights[0]][key]
        rows.append({"statistic": label, "real photos": f"{real:.0f}",
                     **{lv: f"{pooled[lv][key]:.1f}" for lv in lights},
                     "gap (normal)": f"{100 * (got - real) / real:+.1f} %",
                     "target": f"within ±{100 * targets[rel]:.0f} %",
                     "met": abs(got - real) <= targets[rel] * real})
    for c in CLASSES:
        real = np.array(reference["berry_rgb"][c])
        got = pooled[lights[0]]["berry_rgb"][c]
        dist = float(np.linalg.norm(np.array(got) - real)) if got is not None else float("nan")
        rows.append({"statistic": f"mean RGB, {c} berries", "real photos": fmt_rgb(real),
                     **{lv: fmt_rgb(pooled[lv]["berry_rgb"][c]) for lv in lights},
                     "gap (normal)": f"{dist:.1f} (Euclidean)",
                     "target": f"≤ {targets['berry_rgb_distance']:.0f}",
                     "met": bool(dist <= targets["berry_rgb_distance"])})
    real = reference["laplacian_var"]
    got = pooled[lights[0]]["laplacian_var"]
    rows.append({"statistic": "fine texture (Laplacian variance)", "real photos": f"{real:.0f}",
                 **{lv: f"{pooled[lv]['laplacian_var']:.0f}" for lv in lights},
                 "gap (normal)": f"× {got / real:.2f}", "target": f"≥ {targets['texture_ratio']} × real",
                 "met": got >= targets["texture_ratio"] * real})
    return pd.DataFrame(rows).set_index("statistic")


def realism_summary(index: dict, *, n_pictures: int = REAL_STRAWDI_PHOTOS["n_pictures"]) -> tuple[dict, dict]:
    """The domain gap and the occlusion check of a written Dataset-2, from
    :func:`lab.synth.dataset2.synthesize_dataset2`'s index.

    Returns ``(pooled, occlusion)``: ``pooled`` = {light: :func:`pool_statistics` of its
    first ``n_pictures`` pictures in the index's (natural) order, as the real reference was
    measured}; ``occlusion`` = counts over every source picture: occluded key-points, those
    drawn visible, berries with a hidden part, the pictures that have one, and the least
    fraction of a hidden part an occluder covers.
    """
    rows = index["images"]
    lights = list(index["illuminations"])
    pooled = {lv: pool_statistics([r["stats"] for r in rows if r["illumination"] == lv][:n_pictures]) for lv in lights}
    first = [r for r in rows if r["illumination"] == lights[0]]
    occlusion = {
        "occluded_keypoints": int(sum(r["hidden_keypoints"] for r in first)),
        "occluded_keypoints_drawn_visible": int(sum(r["hidden_drawn_visible"] for r in first)),
        "berries_with_hidden_part": int(sum(r["occluded_berries"] for r in first)),
        "pictures_with_hidden_part": int(sum(r["occluded_berries"] > 0 for r in first)),
        "min_occluder_cover": float(min((r["min_occluder_cover"] for r in first), default=1.0)),
    }
    return pooled, occlusion
