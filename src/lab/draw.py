"""The one annotation drawer of the lab: masks, boxes, key-points, skeleton, scores.

Every overlay -- Dataset-2's rendered annotations, the COCO examples of the conversion
stage, the detector's predictions -- goes through :func:`draw_instances`, so a picture
means the same thing in every report.

An *instance* is a dict with any of:

- ``segmentation`` : COCO polygons (flat ``[x0, y0, x1, y1, ...]`` lists, pixels) or RLE;
- ``bbox`` : ``[x, y, w, h]`` pixels (XYWH, as COCO);
- ``keypoints`` : 15 numbers, ``(x, y, v)`` per point in :data:`lab.schema.KEYPOINT_NAMES`
  order; ``v`` is the visibility of an annotation (2 seen, 1 occluded, 0 none) or the
  score of a prediction;
- ``class_id`` : 0 pluckable, 1 unpluckable (:mod:`lab.schema`; COCO ``category_id`` is
  ``class_id + 1``, see :func:`coco_instances`);
- ``score`` : a prediction's confidence (written next to the box; it also marks the
  instance as a prediction, whose key-points are drawn filled whenever ``v > kpt_thresh``);
- ``picking_px`` (with ``picking_estimated``) : the picking point a stage computed
  (filled dot = seen, cross = estimated).

Colours: pluckable red, unpluckable cyan; key-points yellow, cyan, magenta, orange, blue
(KEYPOINT_NAMES order); annotated key-points filled when seen (v = 2), a ring when
occluded (v = 1), absent when v = 0.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from . import schema

__all__ = ["CLASS_COLOURS", "KEYPOINT_COLOURS", "draw_instances", "record_instances", "coco_instances"]

#: RGB outline colour per class id (pluckable, unpluckable)
CLASS_COLOURS: tuple[tuple[int, int, int], ...] = ((255, 80, 80), (80, 255, 255))
#: RGB colour per key-point, KEYPOINT_NAMES order
KEYPOINT_COLOURS: tuple[tuple[int, int, int], ...] = (
    (255, 255, 0), (0, 255, 255), (255, 0, 255), (255, 140, 0), (0, 140, 255))
_OTHER_COLOUR = (255, 255, 255)
_SKELETON_COLOUR = (255, 200, 0)
_PICK_COLOUR = (255, 0, 255)
_SUBPIXEL_SHIFT = 2  # polygons drawn at 1/4 px


def _outlines(segmentation, height: int, width: int) -> list[np.ndarray]:
    """Polygons (or an RLE, through its contours) -> int32 (N, 2) outlines at 1/4 px."""
    if isinstance(segmentation, dict):
        from .masks import mask_to_polygons, segmentation_to_mask

        segmentation = mask_to_polygons(segmentation_to_mask(segmentation, height, width))
    scale = 1 << _SUBPIXEL_SHIFT
    return [np.round(np.reshape(np.asarray(p, float), (-1, 2)) * scale).astype(np.int32)
            for p in segmentation if len(p) >= 6]


def draw_instances(rgb: np.ndarray, instances: Iterable[dict], *, thickness: int = 2,
                   kpt_thresh: float = 0.0) -> np.ndarray:
    """A copy of ``rgb`` ((H, W, 3) uint8) with ``instances`` drawn on it (see the module doc).

    thickness : outline width of masks, px (boxes are 1 px); kpt_thresh : a key-point (and a
    skeleton edge) is drawn only where its ``v`` (both ends') is above this.

    >>> img = np.zeros((20, 20, 3), np.uint8)
    >>> out = draw_instances(img, [{"bbox": [2, 2, 10, 10], "class_id": 0}])
    >>> out[2, 2].tolist(), int(img.sum())
    ([255, 80, 80], 0)
    """
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got shape {rgb.shape}")
    out = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    h, w = out.shape[:2]
    for inst in instances:
        cid = inst.get("class_id")
        col = CLASS_COLOURS[int(cid)] if cid is not None and 0 <= int(cid) < len(CLASS_COLOURS) else _OTHER_COLOUR
        if inst.get("segmentation"):
            cv2.polylines(out, _outlines(inst["segmentation"], h, w), True, col, thickness, cv2.LINE_AA,
                          _SUBPIXEL_SHIFT)
        if inst.get("bbox") is not None:
            x, y, bw, bh = (float(v) for v in inst["bbox"])
            cv2.rectangle(out, (int(round(x)), int(round(y))), (int(round(x + bw)), int(round(y + bh))), col, 1)
        is_pred = "score" in inst
        if inst.get("keypoints") is not None:
            kp = np.reshape(np.asarray(inst["keypoints"], float), (-1, 3))
            for a, b in schema.SKELETON:
                pa, pb = kp[a - 1], kp[b - 1]
                if pa[2] > kpt_thresh and pb[2] > kpt_thresh:
                    cv2.line(out, (int(round(pa[0])), int(round(pa[1]))), (int(round(pb[0])), int(round(pb[1]))),
                             _SKELETON_COLOUR, 1, cv2.LINE_AA)
            for i, (x, y, v) in enumerate(kp):
                if v > kpt_thresh:
                    ring = not is_pred and v == 1
                    cv2.circle(out, (int(round(x)), int(round(y))), 2 + thickness, KEYPOINT_COLOURS[i % 5],
                               2 if ring else -1, cv2.LINE_AA)
        if inst.get("picking_px") is not None:
            u, v = (int(round(z)) for z in inst["picking_px"])
            if inst.get("picking_estimated"):
                cv2.drawMarker(out, (u, v), _PICK_COLOUR, cv2.MARKER_CROSS, 8, 2)
            else:
                cv2.circle(out, (u, v), 4, _PICK_COLOUR, -1)
        if is_pred and inst.get("bbox") is not None:
            name = schema.CLASSES[int(cid)][:3] if cid is not None and 0 <= int(cid) < len(schema.CLASSES) else "?"
            x, y = (int(round(float(v))) for v in inst["bbox"][:2])
            cv2.putText(out, f"{name} {float(inst['score']):.2f}", (x, max(y - 2, 8)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.35, col, 1)
    return out


def record_instances(annotations: Iterable[dict]) -> list[dict]:
    """Detectron-2 record annotations (``category_id`` = class id, ``bbox_mode`` 0 XYXY or
    1 XYWH) -> instances for :func:`draw_instances`.

    >>> record_instances([{"bbox": [1, 2, 5, 8], "bbox_mode": 0, "category_id": 1}])[0]["bbox"]
    [1.0, 2.0, 4.0, 6.0]
    """
    out = []
    for a in annotations:
        inst = {k: a[k] for k in ("segmentation", "keypoints", "score") if k in a}
        inst["class_id"] = int(a["category_id"])
        if "bbox" in a:
            x0, y0, x1, y1 = (float(v) for v in a["bbox"])
            inst["bbox"] = [x0, y0, x1, y1] if int(a.get("bbox_mode", 0)) == 1 else [x0, y0, x1 - x0, y1 - y0]
        out.append(inst)
    return out


def coco_instances(annotations: Iterable[dict]) -> list[dict]:
    """COCO annotations (``category_id`` = class id + 1, ``bbox`` XYWH) -> instances.

    >>> coco_instances([{"bbox": [1, 2, 3, 4], "category_id": 2}])[0]["class_id"]
    1
    """
    out = []
    for a in annotations:
        inst = {k: a[k] for k in ("segmentation", "bbox", "keypoints", "score") if k in a}
        inst["class_id"] = int(a["category_id"]) - 1
        out.append(inst)
    return out
