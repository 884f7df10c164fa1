"""Operating points chosen on a validation split: the score threshold a detector runs at.

:func:`choose_score_threshold` picks the score threshold that maximises one class's F1 (P2's
pluckable precision / recall) on a split with truth, matching as the evaluation does
(:func:`lab.detection.evaluate.match_image`: greedy by score, mask IoU >= ``match_iou``);
:func:`heldout_val_ids` is a seeded hold-out slice of a train split for a data set without
val pictures. The threshold is chosen on val and only then applied to test.
"""

from __future__ import annotations

import math

import numpy as np

from ..schema import CLASSES, COCO_FIRST_ID

__all__ = ["choose_score_threshold", "heldout_val_ids"]


def _f1(tp: int, fp: int, fn: int) -> float:
    return 2 * tp / (2 * tp + fp + fn) if tp else 0.0


def choose_score_threshold(coco_gt, results: list, *, match_iou: float, category: str = "pluckable") -> dict:
    """The score threshold that maximises ``category``'s F1 on ``coco_gt``'s images.

    coco_gt : pycocotools COCO (categories numbered as :func:`lab.schema.coco_categories`);
    results : COCO results (``image_id``, ``category_id``, ``score``, ``segmentation``). Each image
    is matched once with every prediction (:func:`lab.detection.evaluate.match_image`); greedy
    matching by score makes the match at threshold t the first predictions' part of it, so the
    counts at every candidate (each distinct predicted score) follow exactly. Among thresholds of
    equal F1 the highest wins (fewest detections). Returns ``{"threshold", "f1", "precision",
    "recall", "n_images", "tp", "fp", "fn", "n_truth"}`` (precision / recall as fractions, NaN
    where undefined); ``threshold`` None (f1 0) when no prediction of the class matches a berry,
    ``reason`` then says why.
    """
    from .evaluate import match_image

    cat_id = CLASSES.index(category) + COCO_FIRST_ID
    img_ids = sorted(coco_gt.getImgIds())
    n_truth = 0
    scored = []  # (score, matched) of every prediction of the class
    for i in img_ids:
        pairs, fps, fns = match_image(coco_gt, results, i, min_iou=match_iou, score_thresh=-math.inf, cat_id=cat_id)
        n_truth += len(pairs) + len(fns)
        scored += [(float(d["score"]), True) for d, _ in pairs] + [(float(d["score"]), False) for d in fps]
    out = {"n_images": len(img_ids), "n_truth": n_truth}
    if not any(m for _, m in scored):
        reason = (f"no {category} berries in the split" if not n_truth else
                  f"no {category} prediction matches a berry at mask IoU >= {match_iou}")
        return {"threshold": None, "f1": 0.0, "precision": float("nan"), "recall": 0.0 if n_truth else float("nan"),
                "tp": 0, "fp": len(scored), "fn": n_truth, **out, "reason": reason}
    scores = np.array([s for s, _ in scored])
    matched = np.array([m for _, m in scored])
    best = None
    for t in sorted(set(scores.tolist()), reverse=True):
        keep = scores >= t
        tp = int(matched[keep].sum())
        fp = int(keep.sum()) - tp
        fn = n_truth - tp
        f1 = _f1(tp, fp, fn)
        if best is None or f1 > best[1] + 1e-12:
            best = (t, f1, tp, fp, fn)
    t, f1, tp, fp, fn = best
    return {"threshold": float(t), "f1": float(f1), "precision": tp / (tp + fp) if tp + fp else float("nan"),
            "recall": tp / n_truth if n_truth else float("nan"), "tp": tp, "fp": fp, "fn": fn, **out}


def heldout_val_ids(image_ids, *, fraction: float, seed: int, min_images: int) -> list[int]:
    """A seeded hold-out slice of a train split's ``image_ids`` to choose operating points on when
    there are no val pictures: ``max(min_images, ceil(fraction * n))`` ids (never all of them: at
    least one stays to train on) of one ``numpy.random.default_rng(seed)`` permutation of the sorted
    ids, returned sorted. The order the ids come in does not matter. ValueError for a fraction
    outside (0, 1), ``min_images`` < 1 or fewer than two ids.

    >>> heldout_val_ids(range(1, 11), fraction=0.2, seed=0, min_images=1) == heldout_val_ids(
    ...     range(10, 0, -1), fraction=0.2, seed=0, min_images=1)
    True
    >>> len(heldout_val_ids(range(10), fraction=0.1, seed=0, min_images=3)), len(heldout_val_ids(range(2), fraction=0.9, seed=0, min_images=5))
    (3, 1)
    """
    if not 0.0 < float(fraction) < 1.0:
        raise ValueError(f"fraction must lie in (0, 1), got {fraction}")
    if int(min_images) < 1:
        raise ValueError(f"min_images must be at least 1, got {min_images}")
    ids = sorted({int(i) for i in image_ids})
    if len(ids) < 2:
        raise ValueError(f"{len(ids)} image ids: a hold-out needs at least 2 (one to hold out, one to train on)")
    n = min(max(int(min_images), math.ceil(float(fraction) * len(ids))), len(ids) - 1)
    order = np.random.default_rng(int(seed)).permutation(len(ids))
    return sorted(ids[i] for i in order[:n])
