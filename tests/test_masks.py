"""lab.masks (the lead's): polygon area, mask IoU and greedy matching on hand-built squares."""

from __future__ import annotations

import numpy as np
import pytest

from lab import masks


def _square(x, y, s):
    return [[x, y, x + s, y, x + s, y + s, x, y + s]]


def test_square_polygon_area_and_rle_roundtrip():
    m = masks.segmentation_to_mask(_square(2, 3, 10), 20, 20)
    assert m.dtype == bool and m.shape == (20, 20) and m.sum() == 100
    assert m[3:13, 2:12].all()
    rle = masks.to_rle(_square(2, 3, 10), 20, 20)
    assert masks.segmentation_to_mask(rle, 20, 20).sum() == 100


def test_bitmap_to_rle_and_iou_against_a_polygon():
    # a bool mask is one compressed RLE, as COCO stores it; its IoU with a polygon is pycocotools'
    b = np.zeros((20, 20), bool)
    b[3:13, 2:12] = True
    rle = masks.to_rle(b, 20, 20)
    assert rle["size"] == [20, 20] and isinstance(rle["counts"], bytes)
    assert np.array_equal(masks.segmentation_to_mask(rle, 20, 20), b)
    assert masks.mask_iou([_square(2, 3, 10)], [rle], 20, 20)[0, 0] == pytest.approx(1.0)
    assert masks.mask_iou([_square(7, 3, 10)], [b], 20, 20)[0, 0] == pytest.approx(1 / 3)


def test_mask_to_polygons_roundtrip():
    m = np.zeros((20, 20), bool)
    m[4:10, 5:15] = True
    (poly,) = masks.mask_to_polygons(m)
    assert masks.segmentation_to_mask([poly], 20, 20).sum() == pytest.approx(60, abs=16)


def test_iou_of_two_known_squares():
    # 10x10 squares shifted by 5 px: intersection 50, union 150
    ious = masks.mask_iou([_square(0, 0, 10)], [_square(5, 0, 10), _square(30, 30, 5)], 40, 40)
    assert ious.shape == (1, 2)
    assert ious[0, 0] == pytest.approx(1 / 3) and ious[0, 1] == 0.0
    b = masks.segmentation_to_mask(_square(0, 0, 10), 40, 40)
    assert masks.mask_iou([b], [b], 40, 40)[0, 0] == pytest.approx(1.0)
    assert masks.mask_iou([], [b], 40, 40).shape == (0, 1)


def test_greedy_match():
    ious = np.array([[0.9, 0.6, 0.0], [0.8, 0.55, 0.0], [0.0, 0.0, 0.4]])
    # row 0 takes column 0, row 1 the next best free column, row 2 stays below min_iou
    assert masks.greedy_match(ious, min_iou=0.5) == [(0, 0), (1, 1)]
    assert masks.greedy_match(ious, min_iou=0.3) == [(0, 0), (1, 1), (2, 2)]
    assert masks.greedy_match(np.zeros((0, 2)), min_iou=0.5) == []
