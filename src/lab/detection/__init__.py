"""Detectron-2 Mask R-CNN + five key-points (P1): configs, training, evaluation, inference.

One file per job:

- :mod:`.config` -- the ``detection`` params schema (:class:`DetectionConfig`), the lab's
  Detectron-2 keys (:func:`add_strawberry_config`), profiles (:func:`profile_opts`) and the
  frozen config of one model (:func:`build_config`);
- :mod:`.heads` -- the X101-C4 key-point heads; :mod:`.data` -- train augmentations;
- :mod:`.train` -- ``StrawberryTrainer`` (:func:`trainer_class`, Detectron-2's ``DefaultTrainer``
  overriding ``build_evaluator`` / ``build_train_loader``) and :func:`train`;
- :mod:`.evaluate` -- Table III, COCO AP, P2's detector view, picking errors;
- :mod:`.stage` -- the stage runner (:func:`train_and_evaluate`) and the summary across models;
- :mod:`.inference` -- :func:`load_predictor`, :func:`predict_instances`, overlays;
- :mod:`.benchmark` -- the training step side by side, per component, and frame -> robot target;
- :mod:`.targets` -- the ``cpu`` profile's targets and the table that checks them;
- :mod:`.offline` -- ``python -m lab evaluate``; :mod:`.cli` -- ``python -m lab detect``.

Dataset registration is :func:`lab.datasets.register_datasets` / :func:`lab.datasets.register_coco_split`.
Importing this package needs neither detectron2 nor torch (they are imported where used).
"""

from __future__ import annotations

from .cli import add_arguments, main
from .config import (
    BACKBONES,
    BASE_CONFIG,
    CONFIG_DIR,
    DATASETS,
    AugmentConfig,
    BenchmarkConfig,
    DetectionConfig,
    PickingConfig,
    Profile,
    add_strawberry_config,
    build_config,
    check_strawberry_config,
    dataset_name,
    profile_opts,
)
from .data import build_train_augmentations
from .evaluate import (
    detector_metrics,
    illumination_of,
    image_depth,
    keypoint_ap,
    load_coco,
    match_image,
    picking_errors,
    standard_coco,
    table3_metrics,
)
from .benchmark import component_table, serve_benchmark, training_benchmark
from .heads import register_heads
from .targets import Target, TargetsConfig, target_table
from .inference import draw_predictions, drawable_instances, load_predictor, predict_instances, read_rgb
from .stage import (
    benchmark_table,
    coco_table,
    collect_models,
    eval_camera,
    evaluation_metrics,
    metrics_path,
    model_dir,
    p2_table,
    paper_table3,
    picking_table,
    serve_summary,
    summary_metrics,
    summary_path,
    summary_table,
    table3_pivot,
    train_and_evaluate,
)
from .train import train, trainer_class, write_loss_csv

__all__ = [
    "BACKBONES",
    "DATASETS",
    "CONFIG_DIR",
    "BASE_CONFIG",
    "Profile",
    "AugmentConfig",
    "PickingConfig",
    "BenchmarkConfig",
    "DetectionConfig",
    "add_strawberry_config",
    "check_strawberry_config",
    "profile_opts",
    "dataset_name",
    "build_config",
    "register_heads",
    "build_train_augmentations",
    "trainer_class",
    "train",
    "write_loss_csv",
    "load_coco",
    "table3_metrics",
    "keypoint_ap",
    "standard_coco",
    "match_image",
    "illumination_of",
    "detector_metrics",
    "image_depth",
    "picking_errors",
    "model_dir",
    "metrics_path",
    "summary_path",
    "eval_camera",
    "evaluation_metrics",
    "train_and_evaluate",
    "serve_summary",
    "collect_models",
    "summary_metrics",
    "summary_table",
    "table3_pivot",
    "paper_table3",
    "coco_table",
    "p2_table",
    "picking_table",
    "benchmark_table",
    "read_rgb",
    "load_predictor",
    "predict_instances",
    "drawable_instances",
    "draw_predictions",
    "component_table",
    "serve_benchmark",
    "training_benchmark",
    "target_table",
    "Target",
    "TargetsConfig",
    "add_arguments",
    "main",
]
