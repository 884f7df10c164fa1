"""The one place that defines classes, key-points and their COCO metadata.

Class ids follow the published annotations of P1 (Tafuro et al., ICRA 2022):
category 0 = pluckable (nearly ripe / ripe), 1 = unpluckable (unripe, semi-ripe,
over-ripe) -- see ``data/raw/sdi_keypoints/README.md``. Key-point order is that of
the same files.
"""

from __future__ import annotations

__all__ = [
    "CLASSES",
    "PLUCKABLE",
    "UNPLUCKABLE",
    "RIPENESS_TO_CLASS",
    "KEYPOINT_NAMES",
    "KEYPOINT_FLIP_MAP",
    "KEYPOINT_FLIP_INDICES",
    "SKELETON",
    "OKS_SIGMAS",
    "coco_categories",
    "P1_FIRST_ID",
    "COCO_FIRST_ID",
    "UNKNOWN_CLASS",
    "class_index",
    "coco_unknown_category",
]

#: contiguous class ids (Detectron-2 / the published JSON ``category_id``)
CLASSES: tuple[str, ...] = ("pluckable", "unpluckable")
PLUCKABLE, UNPLUCKABLE = 0, 1

#: P1's ripeness stages and the class each maps to
RIPENESS_TO_CLASS: dict[str, int] = {
    "unripe": UNPLUCKABLE,
    "semi_ripe": UNPLUCKABLE,
    "nearly_ripe": PLUCKABLE,
    "ripe": PLUCKABLE,
    "over_ripe": UNPLUCKABLE,
}

#: key-point order of the published annotations (15 numbers: x, y, v per point)
KEYPOINT_NAMES: tuple[str, ...] = ("picking_point", "top", "bottom", "left_grasp", "right_grasp")

#: left/right grasping points are image-relative: a horizontal flip swaps them
KEYPOINT_FLIP_MAP: tuple[tuple[str, str], ...] = (("left_grasp", "right_grasp"),)
KEYPOINT_FLIP_INDICES: tuple[int, ...] = (0, 1, 2, 4, 3)

#: 1-based COCO skeleton: picking point - top - bottom, and the grasp line
SKELETON: tuple[tuple[int, int], ...] = ((1, 2), (2, 3), (4, 5))

#: OKS sigmas, one per key-point. P1 does not publish them; these follow COCO's scale
#: (0.025 for eyes ... 0.107 for hips): the picking point on a thin peduncle and the
#: calyx contact are tight, the grasping points on the flesh outline looser.
OKS_SIGMAS: tuple[float, ...] = (0.025, 0.035, 0.035, 0.05, 0.05)


def coco_categories() -> list[dict]:
    """COCO ``categories`` entries (COCO ids are 1-based: id = class id + 1)."""
    return [
        {
            "id": i + 1,
            "name": name,
            "supercategory": "strawberry",
            "keypoints": list(KEYPOINT_NAMES),
            "skeleton": [list(s) for s in SKELETON],
        }
        for i, name in enumerate(CLASSES)
    ]


#: the two category-id conventions: P1's published JSONs (and Detectron-2 dataset dicts) number the
#: classes from 0, the COCO files the conversion writes (:func:`coco_categories`) from 1
P1_FIRST_ID, COCO_FIRST_ID = 0, 1

#: the category of a berry whose class nobody annotated (a StrawDI root with label PNGs and no
#: key-point JSONs): it is not one of :data:`CLASSES`, so no class-wise score can count it
UNKNOWN_CLASS = "class_unknown"


def class_index(category_id, *, first_id: int) -> int:
    """The class index (into :data:`CLASSES`) of ``category_id`` under the id convention that
    numbers the first class ``first_id`` (:data:`P1_FIRST_ID` 0 or :data:`COCO_FIRST_ID` 1).

    Raises ValueError naming the id for one outside the classes (e.g. a 1-based COCO id read
    as 0-based, or :func:`coco_unknown_category`'s id).

    >>> class_index(0, first_id=P1_FIRST_ID), class_index(2, first_id=COCO_FIRST_ID)
    (0, 1)
    >>> class_index(2, first_id=P1_FIRST_ID)
    Traceback (most recent call last):
    ...
    ValueError: category_id 2 is not a class id under first_id 0 (0 = pluckable, 1 = unpluckable)
    """
    if first_id not in (P1_FIRST_ID, COCO_FIRST_ID):
        raise ValueError(f"first_id must be {P1_FIRST_ID} (P1's JSONs) or {COCO_FIRST_ID} (COCO files), got {first_id!r}")
    try:
        k = int(category_id) - first_id
        ok = float(category_id) == int(category_id) and 0 <= k < len(CLASSES)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        ids = ", ".join(f"{first_id + i} = {c}" for i, c in enumerate(CLASSES))
        raise ValueError(f"category_id {category_id!r} is not a class id under first_id {first_id} ({ids})")
    return k


def coco_unknown_category() -> dict:
    """The COCO ``categories`` entry of berries without a class (:data:`UNKNOWN_CLASS`), id after
    the classes' (3): written only by a conversion of label PNGs without key-point JSONs."""
    return {"id": len(CLASSES) + COCO_FIRST_ID, "name": UNKNOWN_CLASS, "supercategory": "strawberry",
            "keypoints": list(KEYPOINT_NAMES), "skeleton": [list(s) for s in SKELETON]}
