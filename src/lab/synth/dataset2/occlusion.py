"""Occlusion from the annotation: a berry's polygon is its visible part, the rest lies behind something.

A berry's *body* is completed from its polygon and its key-points (the convex hull of the
polygon vertices and the annotated top, bottom and grasping points: a strawberry is convex
in the picture). The part of the body the polygon leaves out, and every key-point marked
occluded (``v = 1``) that no berry covers, lie under an *occluder* the scene paints over
them: a leaf of the plant. The berry's own flesh hides its occluded key-points inside its
polygon (a calyx seen from below), and a neighbouring berry hides what falls in its polygon.

The scene records what each pixel shows in two label maps: ``part`` ((H, W) uint8, one of
:data:`PARTS`) and ``inst`` ((H, W) int16, the index of the berry the pixel belongs to,
-1 for the mulch and leaves). :func:`keypoints_drawn_visible` and
:func:`occluder_coverage` read them back.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = [
    "BACKGROUND", "LEAF", "PEDUNCLE", "CALYX", "FLESH", "PARTS",
    "keypoint", "complete_body", "significant", "hidden_mask", "keypoints_drawn_visible", "occluder_coverage",
]

BACKGROUND, LEAF, PEDUNCLE, CALYX, FLESH = 0, 1, 2, 3, 4
#: names of the ``part`` label values
PARTS: tuple[str, ...] = ("background", "leaf", "peduncle", "calyx", "flesh")

_PICK, _TOP = 0, 1  # key-point order of lab.schema.KEYPOINT_NAMES


def keypoint(ann: dict, j: int, *, min_visibility: int = 1) -> np.ndarray | None:
    """(2,) float32 pixels of key-point ``j`` of ``ann`` if its visibility >= ``min_visibility``.

    >>> keypoint({"keypoints": [1, 2, 2] + [0, 0, 0] * 4}, 0).tolist()
    [1.0, 2.0]
    >>> keypoint({"keypoints": [1, 2, 1] + [0, 0, 0] * 4}, 0, min_visibility=2) is None
    True
    """
    k = ann["keypoints"]
    return np.array(k[3 * j: 3 * j + 2], np.float32) if k[3 * j + 2] >= min_visibility else None


def _poly_points(ann: dict) -> np.ndarray:
    return np.vstack([np.asarray(p, np.float64).reshape(-1, 2) for p in ann["segmentation"]])


def complete_body(ann: dict, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the whole berry, visible or not: the convex hull of its polygon vertices
    and its annotated top, bottom and grasping points (not the picking point, on the stem).

    >>> a = {"segmentation": [[2, 2, 6, 2, 6, 6, 2, 6]], "keypoints": [0, 0, 0] * 2 + [4, 9, 1] + [0, 0, 0] * 2}
    >>> m = complete_body(a, (12, 12)); bool(m[8, 4]), bool(m[8, 1])
    (True, False)
    """
    pts = [_poly_points(ann)]
    for j in (1, 2, 3, 4):
        p = keypoint(ann, j)
        if p is not None:
            pts.append(p[None].astype(np.float64))
    hull = cv2.convexHull(np.round(np.vstack(pts) * 4).astype(np.int32))
    m = np.zeros(shape, np.uint8)
    cv2.fillConvexPoly(m, hull, 1, cv2.LINE_8, 2)
    return m.astype(bool)


def significant(mask: np.ndarray) -> np.ndarray:
    """``mask`` less its slivers under 5 px wide (a polygon and the hull of its own vertices
    differ by such rasterisation seams, which hide nothing): a morphological opening.

    >>> m = np.zeros((20, 20), bool); m[2:12, 2:12] = True; m[15, :] = True
    >>> o = significant(m); bool(o[6, 6]), bool(o[15, 10])
    (True, False)
    """
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, k).astype(bool)


def hidden_mask(ann: dict, body: np.ndarray, polygon: np.ndarray, polygons: np.ndarray, *, radius: float) -> np.ndarray:
    """(H, W) bool: what an occluder must cover for this berry: the :func:`significant` part
    of its body outside its ``polygon`` that no berry's polygon covers (``polygons``, (H, W)
    bool, their union), and a disk of ``radius`` around each occluded key-point no polygon covers."""
    need = significant(body & ~polygon) & ~polygons
    h, w = polygons.shape
    disks = np.zeros((h, w), np.uint8)
    for j in range(5):
        k = ann["keypoints"][3 * j: 3 * j + 3]
        if int(k[2]) != 1:
            continue
        x, y = int(round(k[0])), int(round(k[1]))
        if 0 <= x < w and 0 <= y < h and not polygons[y, x]:
            cv2.circle(disks, (x, y), max(1, int(round(radius))), 1, -1)
    return need | (disks.astype(bool) & ~polygons)


def _exposes(part: int, owner: int, i: int, j: int) -> bool:
    """Does a pixel (``part``, ``owner``) show key-point ``j`` of berry ``i`` (not hide it)?"""
    if part == BACKGROUND:
        return True  # bare mulch where the berry should be: a cut-out, nothing hides it
    if part == CALYX and owner == i:
        return j == _TOP
    if part == PEDUNCLE and owner == i:
        return j == _PICK
    return False  # a leaf, any berry's flesh, another berry's calyx or stem


def keypoints_drawn_visible(part: np.ndarray, inst: np.ndarray, annotations: list[dict]) -> list[tuple[int, int]]:
    """(berry, key-point) pairs marked occluded (``v = 1``) that the picture shows.

    A point is hidden when its pixel shows a leaf, a berry's flesh (its own, from behind, or a
    neighbour's), or another berry's calyx or stem; it is *drawn visible* on bare mulch, on
    its own calyx (the top) or on its own stem (the picking point). Points outside the
    picture are skipped.
    """
    h, w = part.shape
    bad = []
    for i, ann in enumerate(annotations):
        for j in range(5):
            x, y, v = ann["keypoints"][3 * j: 3 * j + 3]
            xi, yi = int(round(x)), int(round(y))
            if int(v) == 1 and 0 <= xi < w and 0 <= yi < h and _exposes(int(part[yi, xi]), int(inst[yi, xi]), i, j):
                bad.append((i, j))
    return bad


def occluder_coverage(part: np.ndarray, inst: np.ndarray, annotations: list[dict], *, min_pixels: int = 1) -> list[dict]:
    """For each berry whose completed body exceeds its polygon by >= ``min_pixels``: the
    fraction of that left-out part the picture covers with something other than the berry
    itself or bare mulch (a leaf, a neighbour's flesh, calyx or stem).

    Returns ``[{"berry": i, "hidden_px": n, "covered": fraction}, ...]``.
    """
    from ...masks import segmentation_to_mask

    h, w = part.shape
    rows = []
    for i, ann in enumerate(annotations):
        poly = segmentation_to_mask(ann["segmentation"], h, w).astype(bool)
        left_out = significant(complete_body(ann, (h, w)) & ~poly)
        n = int(left_out.sum())
        if n < min_pixels:
            continue
        p, o = part[left_out], inst[left_out]
        covered = (p != BACKGROUND) & ~((p == FLESH) & (o == i))
        rows.append({"berry": i, "hidden_px": n, "covered": float(covered.mean())})
    return rows
