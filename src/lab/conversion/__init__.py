"""COCO conversion of the strawberry data sets (stage ``02_dataset_conversion``).

Records from :mod:`lab.datasets` become COCO key-point JSON: categories from
:func:`lab.schema.coco_categories` (1 = pluckable, 2 = unpluckable), boxes grown to
enclose every annotated key-point (P1 section IV-A: a key-point outside its box cannot
be learnt) and clipped to the image, masks from the StrawDI label PNGs where they exist
(RLE, holes kept; the JSON polygons otherwise, and for a berry whose label level disagrees with
its polygon under ``convert.label_disagreement: polygon``), ``area`` from the mask, image ``file_name``
relative to ``info.image_root`` (itself relative to the JSON file: resolves from anywhere). :func:`convert_dataset` writes
``<out>/<dataset>/{train,val,test}.json`` and ``meta.json`` (key-point names, skeleton,
flip map, OKS sigmas, counts) in one atomic step.

Why a margin when growing boxes: Detectron-2's ``load_coco_json`` adds 0.5 px to every
key-point coordinate (COCO's integer-pixel convention), and its heat-map targets drop a
key-point beyond the box's right/bottom edge. 405 of the real StrawDI key-points lie
exactly on such an edge, so boxes are grown to hold ``[k - m, k + m]`` with
m = ``convert.box_margin_px`` of params.yaml (:class:`ConvertConfig`, the stage's schema).

Command line::

    python -m lab convert --format sdi --annotations data/raw/sdi_keypoints/test.zip --out x.json
    python -m lab convert --format sdi --root path/to/StrawDI_Db1 --out sdi.json   # every split, label masks
    python -m lab convert --format dyson --root data/synthetic/dataset1 --out d1.json
"""

from __future__ import annotations

from .config import ConvertConfig, sources_from_config
from .coco import LabelDisagreementWarning, label_disagreements, grow_box, clip_box, berry_box, box_holds_keypoints, polygon_area, assign_splits, records_to_coco, coco_summary, convert_dataset, output_problems, convert_sources
from .tables import (count_table, visibility_table, containment, label_iou_summary, label_iou_table,
                     label_disagreement_table, stage_metrics,
                     draw_example)
from .report import (source_table, read_outputs, visibility_by_dataset, containment_table, example_images,
                     metrics_table, check_conversion)
from .cli import add_arguments, main

__all__ = [
    "ConvertConfig",
    "LabelDisagreementWarning",
    "label_disagreements",
    "label_disagreement_table",
    "sources_from_config",
    "grow_box",
    "clip_box",
    "berry_box",
    "box_holds_keypoints",
    "polygon_area",
    "assign_splits",
    "records_to_coco",
    "coco_summary",
    "convert_dataset",
    "output_problems",
    "convert_sources",
    "count_table",
    "visibility_table",
    "containment",
    "label_iou_summary",
    "label_iou_table",
    "stage_metrics",
    "draw_example",
    "source_table",
    "read_outputs",
    "visibility_by_dataset",
    "containment_table",
    "example_images",
    "metrics_table",
    "check_conversion",
    "add_arguments",
    "main",
]
