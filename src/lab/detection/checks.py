"""The detection notebooks' final checks and example selection, as tested functions.

Each check raises AssertionError naming what is wrong, so the pipeline stops at the stage that
produced it (``notebooks/03_train_detector.ipynb``, ``notebooks/03_detectron2_backbones.ipynb``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from ..io import read_json

__all__ = ["check_models", "check_model", "check_summary", "example_images"]


def check_models(models: list[dict]) -> None:
    """Every model's metrics: a finite final loss, Table III APs (pluckable) in [0, 100] or None.

    >>> check_models([{"backbone": "b", "dataset": "d", "final_total_loss": float("nan"), "table3": {}}])
    Traceback (most recent call last):
    ...
    AssertionError: b d: training loss is not finite
    """
    assert models, "no model metrics found"
    for x in models:
        assert math.isfinite(x["final_total_loss"]), f"{x['backbone']} {x['dataset']}: training loss is not finite"
        for task in ("segm", "keypoints"):
            for k, v in x["table3"][task]["pluckable"].items():
                assert v is None or 0 <= v <= 100, f"{x['backbone']} {x['dataset']}: {task} pluckable {k} = {v}"


def check_model(metrics_path: str | os.PathLike, model_dir: str | os.PathLike, examples: list, models: list[dict]) -> None:
    """One trained model: :func:`check_models`, its metrics file and weights exist, and every seen
    picking point of the example predictions (``[(image shape, predict_instances result)]``) is finite
    and inside the image (1 px slack)."""
    check_models(models)
    assert Path(metrics_path).is_file(), f"{metrics_path}: metrics file not written"
    assert (Path(model_dir) / "model_final.pth").is_file(), f"{model_dir}: model_final.pth not written"
    for shape, inst in examples:
        for i in inst:
            u, v = i["picking_px"]
            assert math.isfinite(u) and math.isfinite(v), "a picking point is not finite"
            if i["picking_visible"]:
                assert -1 <= u <= shape[1] and -1 <= v <= shape[0], "a seen picking point lies outside the image"


def check_summary(summary_path: str | os.PathLike, models: list[dict], serve: dict) -> None:
    """The summary: :func:`check_models`, the file holds exactly ``summary_metrics(models, serve)``, and
    the frame -> robot benchmark timed at least one frame."""
    from .summary import summary_metrics

    check_models(models)
    assert Path(summary_path).is_file(), f"{summary_path}: summary not written"
    assert read_json(summary_path) == summary_metrics(models, serve=serve), f"{summary_path}: differs from the models"
    assert serve["n_frames"] >= 1 and 0 <= serve["outside_forward_fraction"] < 1, f"serve benchmark: {serve}"


def example_images(cfg, model_dir: str | os.PathLike, *, n: int):
    """(COCO eval split, predictor, its first ``n`` images by id) of one trained model (the eval
    subset the stage wrote when ``eval_max_images`` is set)."""
    from .evaluate import load_coco
    from .inference import load_predictor

    model_dir = Path(model_dir)
    gt_file = model_dir / f"eval_gt_{cfg.eval_split}.json"
    gt = load_coco(gt_file if gt_file.exists() else Path(cfg.coco_root) / cfg.dataset / f"{cfg.eval_split}.json")
    ims = sorted(gt.imgs.values(), key=lambda im: im["id"])[:n]
    return gt, load_predictor(model_dir), ims
