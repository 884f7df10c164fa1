"""Training: Detectron-2's ``DefaultTrainer`` with the lab's evaluator, loader and writers.

:func:`trainer_class` builds ``StrawberryTrainer`` on demand (importing the package needs no
detectron2); :func:`train` runs it through ``detectron2.engine.launch``.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from ..io import atomic_path, write_json
from .data import build_train_augmentations
from .heads import register_c4_keypoint_heads

__all__ = ["trainer_class", "train", "write_loss_csv"]


def trainer_class():
    """``StrawberryTrainer``: ``DefaultTrainer`` overriding ``build_evaluator`` (COCOEvaluator with
    the schema's OKS sigmas, pure-Python COCOeval), ``build_train_loader`` (the lab's
    augmentations) and ``build_writers`` (no TensorBoard)."""
    from detectron2.data import DatasetMapper, build_detection_train_loader
    from detectron2.engine import DefaultTrainer
    from detectron2.evaluation import COCOEvaluator

    class StrawberryTrainer(DefaultTrainer):
        """Detectron-2's DefaultTrainer with the lab's evaluator, train-time augmentation and writers."""

        @classmethod
        def build_evaluator(cls, cfg, dataset_name, output_folder=None):
            tasks = ["bbox"] + (["segm"] if cfg.MODEL.MASK_ON else []) + (["keypoints"] if cfg.MODEL.KEYPOINT_ON else [])
            return COCOEvaluator(
                dataset_name,
                tasks=tasks,
                output_dir=output_folder or os.path.join(cfg.OUTPUT_DIR, "inference"),
                use_fast_impl=False,  # Detectron-2 built without its C++ COCO evaluator
                kpt_oks_sigmas=cfg.TEST.KEYPOINT_OKS_SIGMAS,
            )

        @classmethod
        def build_train_loader(cls, cfg):
            mapper = DatasetMapper(cfg, is_train=True, augmentations=build_train_augmentations(cfg))
            return build_detection_train_loader(cfg, mapper=mapper)

        def build_writers(self):
            # Detectron-2's default_writers minus TensorboardXWriter (tensorboard is not
            # installed): console printer + OUTPUT_DIR/metrics.json
            from detectron2.utils.events import CommonMetricPrinter, JSONWriter

            return [CommonMetricPrinter(self.max_iter), JSONWriter(os.path.join(self.cfg.OUTPUT_DIR, "metrics.json"))]

    return StrawberryTrainer


def _train_worker(cfg, registrations: list, coco_root: str | None) -> None:
    import torch
    from detectron2.utils import comm
    from detectron2.utils.logger import setup_logger

    from ..datasets import register_coco_split, register_datasets

    torch.set_flush_denormal(True)  # ~2x faster on CPU for a from-scratch model
    register_c4_keypoint_heads()
    if coco_root:
        register_datasets(coco_root)
    for name, js, root in registrations:
        register_coco_split(name, js, root)
    if not logging.getLogger("detectron2").handlers:
        setup_logger(output=cfg.OUTPUT_DIR, distributed_rank=comm.get_rank(), name="detectron2")
    trainer = trainer_class()(cfg)
    trainer.resume_or_load(resume=False)
    trainer.train()
    if comm.is_main_process():
        hist = trainer.storage.history
        losses = {}
        for key in trainer.storage.histories():
            if key.startswith("loss") or key in ("total_loss", "time", "lr"):
                losses[key] = [[int(it), float(v)] for v, it in hist(key).values()]
        write_json(Path(cfg.OUTPUT_DIR) / "loss_history.json", losses)
        write_loss_csv(Path(cfg.OUTPUT_DIR) / "losses.csv", losses)
        with atomic_path(Path(cfg.OUTPUT_DIR) / "config.yaml") as tmp:
            tmp.write_text(cfg.dump())


def write_loss_csv(path: str | os.PathLike, losses: dict) -> None:
    """Losses per iteration as CSV (``dvc plots``): iteration + one column per loss.

    losses : {key: [[iteration, value], ...]}; keys other than ``loss*`` / ``total_loss`` are left out.
    """
    keys = sorted(k for k in losses if k.startswith("loss") or k == "total_loss")
    table: dict = {}
    for k in keys:
        for it, v in losses[k]:
            table.setdefault(it, {})[k] = v
    lines = [",".join(["iteration", *keys])]
    lines += [",".join([str(it), *(f"{table[it].get(k, float('nan')):.6g}" for k in keys)]) for it in sorted(table)]
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n")


def train(cfg, *, num_gpus: int, registrations: list | None = None, coco_root: str | os.PathLike | None = None) -> Path:
    """Train ``cfg`` with Detectron-2's DefaultTrainer through ``detectron2.engine.launch``
    (``num_gpus`` processes; 1 = this process). Each worker registers the conversion stage's
    sets under ``coco_root`` (:func:`lab.datasets.register_datasets`) and the
    (name, json, image_root) triples of ``registrations`` (:func:`lab.datasets.register_coco_split`).
    Writes OUTPUT_DIR/model_final.pth, config.yaml, metrics.json (Detectron-2's log),
    loss_history.json and losses.csv (every iteration)."""
    from detectron2.engine import launch

    Path(cfg.OUTPUT_DIR).mkdir(parents=True, exist_ok=True)
    launch(_train_worker, int(num_gpus), dist_url="auto",
           args=(cfg, list(registrations or []), str(coco_root) if coco_root else None))
    return Path(cfg.OUTPUT_DIR)
