"""Operating points from val (lab.detection.operating): the F1-best score threshold on a hand-built
COCO split with known counts at every threshold, and the seeded hold-out slice of a train split."""

from __future__ import annotations

import pytest

from lab.detection import evaluate, operating
from lab.detection.offline import _coco_from_dict
from lab.schema import coco_categories


def _sq(x, y, s=4):
    return [[x, y, x + s, y, x + s, y + s, x, y + s]]


def _gt(i, img, x, y, cat=1):
    return {"id": i, "image_id": img, "category_id": cat, "iscrowd": 0, "bbox": [x, y, 4, 4], "area": 16.0,
            "segmentation": _sq(x, y), "keypoints": [0.0] * 15, "num_keypoints": 0}


def _dt(img, x, y, score, cat=1):
    return {"image_id": img, "category_id": cat, "score": score, "bbox": [x, y, 4, 4], "segmentation": _sq(x, y)}


def _split():
    """Two 20 x 20 images, categories from 1 (1 = pluckable). Pluckable berries A (1, 1), B (8, 1),
    C (1, 8) in image 1 and D (8, 8) in image 2 (never found); an unpluckable berry E at (14, 14)."""
    images = [{"id": k, "file_name": f"{k}.png", "width": 20, "height": 20} for k in (1, 2)]
    anns = [_gt(1, 1, 1, 1), _gt(2, 1, 8, 1), _gt(3, 1, 1, 8), _gt(4, 2, 8, 8), _gt(5, 1, 14, 14, cat=2)]
    results = [_dt(1, 1, 1, 0.9),             # A: true positive
               _dt(1, 14, 1, 0.8),            # on nothing: false positive
               _dt(1, 8, 1, 0.7),             # B
               _dt(1, 1, 8, 0.3),             # C
               _dt(2, 14, 1, 0.2),            # on nothing
               _dt(1, 1, 8, 0.95, cat=2),     # another class: not counted
               _dt(1, 14, 14, 0.6, cat=2)]
    return _coco_from_dict({"images": images, "annotations": anns, "categories": coco_categories()}), results


def test_threshold_maximises_pluckable_f1_with_exact_counts():
    gt, results = _split()
    # per threshold (tp, fp, fn): 0.9 (1, 0, 3) F1 .4; 0.8 (1, 1, 3) .33; 0.7 (2, 1, 2) .57; 0.3 (3, 1, 1) .75;
    # 0.2 (3, 2, 1) .67
    op = operating.choose_score_threshold(gt, results, match_iou=0.5)
    assert op["threshold"] == 0.3 and op["f1"] == pytest.approx(0.75)
    assert (op["precision"], op["recall"], op["n_images"]) == (0.75, 0.75, 2)
    assert (op["tp"], op["fp"], op["fn"], op["n_truth"]) == (3, 1, 1, 4)
    # the same counts as the evaluation's own matching at that threshold
    p2 = evaluate.detector_metrics(gt, results, score_thresh=op["threshold"], match_iou=0.5)["all"]
    assert (p2["pluckable_tp"], p2["pluckable_fp"], p2["pluckable_fn"]) == (3, 1, 1)
    # unpluckable: one prediction on E at 0.6 (tp), one on C (fp) at 0.95: 0.95 gives F1 0, 0.6 gives 2/3
    un = operating.choose_score_threshold(gt, results, match_iou=0.5, category="unpluckable")
    assert un["threshold"] == 0.6 and un["f1"] == pytest.approx(2 / 3) and (un["tp"], un["fp"]) == (1, 1)


def test_equal_scores_count_together_and_no_match_says_why():
    gt, results = _split()
    # A found at 0.9 and a false positive at 0.5 on image 2 only: 0.9 gives (1, 0, 3) F1 0.4, 0.5 (1, 1, 3) 0.33
    op = operating.choose_score_threshold(gt, [results[0], _dt(2, 14, 1, 0.5)], match_iou=0.5)
    assert op["threshold"] == 0.9 and op["f1"] == pytest.approx(0.4)
    # two predictions of the same score: both in at that threshold, each matched to its own berry
    op = operating.choose_score_threshold(gt, [_dt(1, 1, 1, 0.9), _dt(1, 8, 1, 0.9)], match_iou=0.5)
    assert op["threshold"] == 0.9 and (op["tp"], op["fp"]) == (2, 0)
    none = operating.choose_score_threshold(gt, [_dt(1, 14, 1, 0.8)], match_iou=0.5)
    assert none["threshold"] is None and none["f1"] == 0.0 and "no pluckable prediction matches" in none["reason"]
    strict = operating.choose_score_threshold(gt, results, match_iou=0.99)  # shifted by 0: IoU 1, still found
    assert strict["threshold"] == 0.3


def test_heldout_val_ids_seeded_sized_and_never_all():
    ids = list(range(1, 101))
    a = operating.heldout_val_ids(ids, fraction=0.1, seed=3, min_images=5)
    assert a == operating.heldout_val_ids(ids[::-1], fraction=0.1, seed=3, min_images=5) and len(a) == 10
    assert a == sorted(a) and set(a) <= set(ids) and a != operating.heldout_val_ids(ids, fraction=0.1, seed=4, min_images=5)
    assert len(operating.heldout_val_ids(ids, fraction=0.01, seed=3, min_images=5)) == 5
    assert operating.heldout_val_ids([7, 9], fraction=0.5, seed=0, min_images=3) in ([7], [9])
    for bad, match in (({"fraction": 0.0}, "fraction"), ({"fraction": 1.0}, "fraction"), ({"min_images": 0}, "min_images")):
        with pytest.raises(ValueError, match=match):
            operating.heldout_val_ids(ids, **{"fraction": 0.1, "seed": 0, "min_images": 1, **bad})
    with pytest.raises(ValueError, match="at least 2"):
        operating.heldout_val_ids([1], fraction=0.5, seed=0, min_images=1)
