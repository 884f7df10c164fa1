"""Instance masks: polygons, RLE, bitmaps, IoU and matching -- one implementation each.

Polygons are COCO/Detectron-2 ``segmentation`` lists (flat ``[x0, y0, x1, y1, ...]``, pixels);
they are rasterised with pycocotools, exactly as Detectron-2 turns them into training masks
and as COCOeval scores them, so a mask means the same thing in every stage.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

#: contours are traced on the mask upsampled this many times (see :func:`mask_to_polygons`)
_TRACE_UPSAMPLE = 4

__all__ = ["to_rle", "segmentation_to_mask", "mask_to_polygons", "mask_iou", "greedy_match"]


def to_rle(segmentation, height: int, width: int) -> dict:
    """Polygons, uncompressed RLE, compressed RLE or an (H, W) bool mask -> one compressed RLE
    (a union of the polygons).

    >>> m = np.zeros((4, 4), bool); m[1:3, 1:3] = True
    >>> r = to_rle(m, 4, 4); r["size"], r["counts"]
    ([4, 4], b'52203')
    """
    from pycocotools import mask as mask_utils

    if isinstance(segmentation, np.ndarray):
        return mask_utils.encode(np.asfortranarray(segmentation.astype(np.uint8)))
    if isinstance(segmentation, dict):
        if isinstance(segmentation.get("counts"), list):
            return mask_utils.frPyObjects(segmentation, height, width)
        return segmentation
    polys = [list(map(float, p)) for p in segmentation if len(p) >= 6]
    if not polys:
        return mask_utils.encode(np.zeros((height, width), np.uint8, order="F"))
    return mask_utils.merge(mask_utils.frPyObjects(polys, height, width))


def segmentation_to_mask(segmentation, height: int, width: int) -> np.ndarray:
    """A COCO segmentation (polygons or RLE) -> (H, W) bool mask.

    >>> int(segmentation_to_mask([[1, 1, 5, 1, 5, 5, 1, 5]], 8, 8).sum())
    16
    """
    from pycocotools import mask as mask_utils

    return mask_utils.decode(to_rle(segmentation, height, width)).astype(bool)


def mask_to_polygons(mask, *, min_area: float = 1.0) -> list[list[float]]:
    """(H, W) bool mask -> outer contours as COCO polygons that rasterise back to the mask.

    OpenCV's contours run through the centres of the edge pixels; under the COCO convention
    (pixel (x, y) is the square [x, x+1) x [y, y+1), inside when its centre is) such a polygon
    loses about half of the edge pixels. So the contour is traced on the mask upsampled 4x
    (nearest) and mapped back, which puts it 1/8 px inside the pixel edges: pycocotools then
    gives back exactly the mask (holes aside: outer contours only). Contours of less than
    ``min_area`` px^2 are dropped.

    >>> m = np.zeros((8, 8), bool); m[2:5, 3:7] = True
    >>> bool((segmentation_to_mask(mask_to_polygons(m), 8, 8) == m).all())
    True
    """
    import cv2

    up = cv2.resize(np.asarray(mask, np.uint8), None, fx=_TRACE_UPSAMPLE, fy=_TRACE_UPSAMPLE,
                    interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(up, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    polys = []
    for c in contours:
        c = (c.reshape(-1, 2).astype(np.float64) + 0.5) / _TRACE_UPSAMPLE
        if len(c) >= 3 and cv2.contourArea(c.astype(np.float32)) >= min_area:
            polys.append([float(v) for v in c.ravel()])
    return polys


def mask_iou(dts: Sequence, gts: Sequence, height: int, width: int) -> np.ndarray:
    """(len(dts), len(gts)) mask IoU of two lists of segmentations (polygons, RLE or bool masks)."""
    from pycocotools import mask as mask_utils

    if len(dts) == 0 or len(gts) == 0:
        return np.zeros((len(dts), len(gts)))
    return np.asarray(mask_utils.iou([to_rle(d, height, width) for d in dts], [to_rle(g, height, width) for g in gts],
                                     [0] * len(gts)), dtype=float)


def greedy_match(ious, *, min_iou: float) -> list[tuple[int, int]]:
    """COCO-style greedy matching: rows (detections, best score first) take in turn the
    unmatched column (truth) of highest IoU, if that IoU is at least ``min_iou``.

    ious : (D, G) array. Returns the matched ``(row, column)`` pairs in row order.

    >>> greedy_match(np.array([[0.6, 0.8], [0.7, 0.1]]), min_iou=0.5)
    [(0, 1), (1, 0)]
    """
    ious = np.asarray(ious, dtype=float)
    used: set[int] = set()
    pairs = []
    for i in range(ious.shape[0]):
        best, bj = min_iou, -1
        for j in range(ious.shape[1]):
            if j not in used and ious[i, j] >= best:
                best, bj = ious[i, j], j
        if bj >= 0:
            used.add(bj)
            pairs.append((i, bj))
    return pairs
