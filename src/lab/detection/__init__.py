"""Detectron-2 Mask R-CNN + five key-points (P1): configs, training, evaluation, inference.

One file per job:

- :mod:`.config` -- the ``detection`` params schema (:class:`DetectionConfig`), the lab's
  Detectron-2 keys (:func:`add_strawberry_config`), profiles (:func:`profile_opts`) and the
  frozen config of one model (:func:`build_config`);
- :mod:`.heads` -- the X101-C4 key-point heads; :mod:`.backbones` -- the robot's RegNet-FPN backbone;
  :mod:`.augmentation` -- train augmentations;
- :mod:`.train` -- ``StrawberryTrainer`` (:func:`trainer_class`, Detectron-2's ``DefaultTrainer``
  overriding ``build_evaluator`` / ``build_train_loader``) and :func:`train`;
- :mod:`.evaluate` -- Table III, COCO AP, P2's detector view, picking errors;
- :mod:`.operating` -- the score threshold chosen on val (the operating point);
- :mod:`.runner` -- the stage runner (:func:`train_and_evaluate`: schedule, training, val operating point, scores);
- :mod:`.summary` -- the summary across models (Table III at equal training time, the tables);
- :mod:`.inference` -- :func:`load_predictor`, :func:`predict_instances`, overlays;
- :mod:`.benchmark` -- the training step on every compute path side by side, per component, and the
  PyTorch vs exported forward pass (frame -> robot targets: :mod:`lab.robot.benchmark`);
- :mod:`.export` -- the backbone exported to OpenVINO for CPU inference;
- :mod:`.targets` -- the ``cpu`` profile's targets and the table that checks them;
- :mod:`.offline` -- ``python -m lab evaluate``; :mod:`.cli` -- ``python -m lab detect``;
- :mod:`.sim_to_real` -- real pictures as a training set (stage 06): the real-picture models, fine-tuning
  from the renders and the data-efficiency curve (issue 20).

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
    P1_BACKBONES,
    RENDER_DATASETS,
    AugmentConfig,
    BenchmarkConfig,
    DetectionConfig,
    ModelSpec,
    PickingConfig,
    Profile,
    add_strawberry_config,
    build_config,
    check_init,
    check_strawberry_config,
    dataset_name,
    init_weights,
    profile_opts,
    schedule,
)
from .augmentation import build_train_augmentations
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
from .backbones import register_backbones
from .checks import check_model, check_models, check_summary, example_images
from .benchmark import FORCED_PATHS, component_table, inference_benchmark, training_benchmark
from .export import export_backbone, export_for_inference, exported_backbone_path, use_exported
from .heads import register_heads
from .targets import Target, TargetsConfig, target_table
from .inference import (
    draw_predictions,
    drawable_instances,
    load_predictor,
    predict_instances,
    read_model_config,
    read_rgb,
    read_strawberry_config,
)
from .runner import (
    HOW_TO_ENABLE_REAL,
    benchmarked_models,
    eval_camera,
    evaluation_metrics,
    metrics_path,
    model_dir,
    summary_path,
    skipped_model_metrics,
    train_and_evaluate,
    train_pictures,
    probe_step_s,
    val_split_file,
    operating_point,
    link_against_scratch,
)
from .summary import (
    benchmark_table,
    budget_table,
    coco_table,
    collect_models,
    learning_curve_table,
    p2_table,
    paper_table3,
    picking_table,
    plot_learning_curves,
    summary_metrics,
    summary_table,
    table3_pivot,
    time_to_box,
)
from .train import MEMORY_FORMATS, check_init_weights, compute_path, cpu_isa, resolve_memory_format, train, trainer_class, write_loss_csv

__all__ = [
    "BACKBONES",
    "DATASETS",
    "RENDER_DATASETS",
    "check_init",
    "init_weights",
    "check_init_weights",
    "HOW_TO_ENABLE_REAL",
    "benchmarked_models",
    "train_pictures",
    "skipped_model_metrics",
    "CONFIG_DIR",
    "BASE_CONFIG",
    "Profile",
    "AugmentConfig",
    "PickingConfig",
    "BenchmarkConfig",
    "DetectionConfig",
    "ModelSpec",
    "add_strawberry_config",
    "check_strawberry_config",
    "profile_opts",
    "schedule",
    "probe_step_s",
    "val_split_file",
    "operating_point",
    "link_against_scratch",
    "learning_curve_table",
    "budget_table",
    "time_to_box",
    "plot_learning_curves",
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
    "FORCED_PATHS",
    "check_model",
    "check_models",
    "check_summary",
    "example_images",
    "inference_benchmark",
    "register_backbones",
    "export_backbone",
    "export_for_inference",
    "exported_backbone_path",
    "use_exported",
    "read_model_config",
    "read_strawberry_config",
    "P1_BACKBONES",
    "MEMORY_FORMATS",
    "cpu_isa",
    "compute_path",
    "resolve_memory_format",
    "training_benchmark",
    "target_table",
    "Target",
    "TargetsConfig",
    "add_arguments",
    "main",
]
