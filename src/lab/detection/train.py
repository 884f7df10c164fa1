"""Training: Detectron-2's ``DefaultTrainer`` with the lab's evaluator, loader, writers and CPU step.

:func:`trainer_class` builds ``StrawberryTrainer`` on demand (importing the package needs no
detectron2); :func:`train` runs it in one or more processes (:mod:`lab.detection.distributed`).

Precision (``cfg.STRAWBERRY.PRECISION``, resolved by :func:`resolve_precision` when the config is
built): ``bf16`` runs each CPU step under ``torch.autocast("cpu", torch.bfloat16)``
(:class:`Bf16Step` -- Detectron-2's ``AMPTrainer`` is CUDA-only; bf16 needs no grad scaler);
``amp`` is Detectron-2's ``AMPTrainer`` on CUDA; ``fp32`` is Detectron-2's ``SimpleTrainer``.
``cfg.STRAWBERRY.CHANNELS_LAST`` stores the model's weights NHWC: resolved from the profile's
``memory_format`` by :func:`resolve_memory_format` -- ``auto`` takes channels_last only with bf16, the
one path where it measured faster (on an AVX2 CPU in fp32 it made the step 35 % slower: issue 21).
:func:`cpu_isa` names the instruction set the kernels run on; :func:`compute_path` the path taken.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from ..io import atomic_path, write_json
from .augmentation import build_train_augmentations
from .backbones import register_backbones
from .heads import register_heads

__all__ = ["PRECISIONS", "MEMORY_FORMATS", "cpu_isa", "cpu_bf16_supported", "resolve_precision",
           "resolve_memory_format", "compute_path", "bf16_step_class", "trainer_class",
           "setup_torch", "check_init_weights", "train", "BEST_METRIC", "EarlyStop", "best_checkpoint_hook_class", "write_loss_csv", "learning_curve"]

#: precision settings of a profile: auto picks bf16 on a CPU with AVX-512-BF16 / AMX, CUDA AMP on a GPU
PRECISIONS = ("auto", "bf16", "fp32", "amp")
#: memory layouts of a profile: auto picks channels_last where it measured faster (with bf16)
MEMORY_FORMATS = ("auto", "channels_last", "contiguous")


def cpu_isa() -> str:
    """The widest CPU instruction set torch's kernels use here: ``AMX-BF16``, ``AVX-512-BF16``,
    ``AVX-512``, ``AVX2`` or ``default`` (torch's ATen dispatch level plus oneDNN's bf16 units)."""
    import torch

    if torch.cpu._is_amx_tile_supported():
        return "AMX-BF16"
    if torch.cpu._is_avx512_bf16_supported():
        return "AVX-512-BF16"
    return {"AVX512": "AVX-512", "AVX2": "AVX2"}.get(torch.backends.cpu.get_cpu_capability(), "default")


def cpu_bf16_supported() -> bool:
    """True when this CPU runs bf16 natively (AVX-512-BF16 or AMX), where autocast pays off."""
    import torch

    return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


def resolve_precision(requested: str, *, device: str) -> str:
    """The precision a model trains with: ``requested`` (one of :data:`PRECISIONS`) on ``device``.

    ``auto``: ``amp`` on CUDA, ``bf16`` on a CPU that supports it, else ``fp32``. ``bf16`` on a CPU
    without native bf16 and ``amp`` without CUDA fall back to ``fp32`` (logged).

    >>> resolve_precision("fp32", device="cpu")
    'fp32'
    >>> resolve_precision("amp", device="cpu")
    'fp32'
    """
    if requested not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got '{requested}'")
    if device.startswith("cuda"):
        return "amp" if requested in ("auto", "amp") else ("fp32" if requested == "bf16" else requested)
    if requested == "auto":
        return "bf16" if cpu_bf16_supported() else "fp32"
    if requested == "bf16" and not cpu_bf16_supported():
        logging.getLogger(__name__).warning("bf16 requested but this CPU has no native bf16: training in fp32")
        return "fp32"
    return "fp32" if requested == "amp" else requested


def resolve_memory_format(requested: str, *, precision: str) -> bool:
    """Whether a model runs channels_last (NHWC): ``requested`` (one of :data:`MEMORY_FORMATS`) given the
    resolved ``precision``. ``auto`` follows the measurements of issue 21: channels_last with bf16
    (oneDNN's bf16 kernels are NHWC-native: 0.52 -> 0.25 s per trunk step on the AMX Xeon), plain
    NCHW in fp32 (NHWC made the fp32 step 35 % slower on an AVX2 EPYC) and with CUDA AMP.

    >>> resolve_memory_format("auto", precision="fp32"), resolve_memory_format("auto", precision="bf16")
    (False, True)
    >>> resolve_memory_format("channels_last", precision="fp32")
    True
    """
    if requested not in MEMORY_FORMATS:
        raise ValueError(f"memory_format must be one of {', '.join(MEMORY_FORMATS)}, got '{requested}'")
    if requested == "auto":
        return precision == "bf16"
    return requested == "channels_last"


def compute_path(precision: str, channels_last: bool) -> str:
    """The name of a compute path, e.g. ``bf16+channels_last`` or ``fp32+nchw``.

    >>> compute_path("fp32", False)
    'fp32+nchw'
    """
    return f"{precision}+{'channels_last' if channels_last else 'nchw'}"


def bf16_step_class():
    """``Bf16Step``: Detectron-2's ``SimpleTrainer`` whose ``run_step`` runs the forward pass (and
    the losses) under CPU bf16 autocast; backward and the optimizer step as Detectron-2's."""
    import torch
    from detectron2.engine import SimpleTrainer

    class Bf16Step(SimpleTrainer):
        """One training step in bf16 autocast on the CPU (weights and optimizer stay fp32)."""

        def run_step(self):
            assert self.model.training, "[Bf16Step] model was changed to eval mode!"
            start = time.perf_counter()
            data = next(self._data_loader_iter)
            data_time = time.perf_counter() - start
            with torch.autocast("cpu", dtype=torch.bfloat16):
                loss_dict = self.model(data)
            loss_dict = {k: v.float() for k, v in loss_dict.items()}
            losses = sum(loss_dict.values())
            self.optimizer.zero_grad()
            losses.backward()
            self._write_metrics(loss_dict, data_time)
            self.optimizer.step()

    return Bf16Step


#: the val metric the best checkpoint and early stopping follow (Detectron-2's COCOEvaluator name)
BEST_METRIC = "bbox/AP50"


class EarlyStop(BaseException):
    """Raised by the best-checkpoint hook when the val metric stopped improving: a BaseException, so that
    Detectron-2's training loop neither logs it as a failure nor skips its ``after_train`` hooks."""


def best_checkpoint_hook_class():
    """``BestAndEarlyStop``: Detectron-2's ``BestCheckpointer`` on :data:`BEST_METRIC` (``model_best.pth``
    whenever the val metric improves) that raises :class:`EarlyStop` after ``patience`` evaluations
    without improvement (0: never)."""
    from detectron2.engine.hooks import BestCheckpointer

    class BestAndEarlyStop(BestCheckpointer):
        def __init__(self, eval_period, checkpointer, *, patience: int):
            super().__init__(eval_period, checkpointer, BEST_METRIC, mode="max")
            self.patience = int(patience)
            self.evals_since_best = 0

        def _best_checking(self):
            before = self.best_iter
            super()._best_checking()
            if self.best_iter is not None:
                self.evals_since_best = 0 if self.best_iter != before else self.evals_since_best + 1

        def after_step(self):
            from detectron2.utils import comm

            super().after_step()  # a periodic evaluation (the last one, at the end, runs in after_train)
            next_iter = self.trainer.iter + 1
            if not (self._period > 0 and next_iter % self._period == 0 and next_iter != self.trainer.max_iter):
                return
            stop = bool(self.patience and self.best_iter is not None and self.evals_since_best >= self.patience)
            if comm.get_world_size() > 1:  # rank 0 holds the val metric: every rank stops with it
                stop = bool(comm.all_gather(stop)[0])
            if stop:
                best = "" if self.best_iter is None else f" on {self.best_metric:.2f} (iteration {self.best_iter + 1})"
                raise EarlyStop(f"early stop at iteration {next_iter}: val {BEST_METRIC} has not improved{best} "
                                f"for {self.patience} evaluations")

    return BestAndEarlyStop


def trainer_class():
    """``StrawberryTrainer``: ``DefaultTrainer`` overriding ``build_model`` (channels_last),
    ``build_evaluator`` (COCOEvaluator with the schema's OKS sigmas, pure-Python COCOeval),
    ``build_train_loader`` (the lab's augmentations), ``build_writers`` (no TensorBoard) and
    the step (:func:`bf16_step_class` when ``STRAWBERRY.PRECISION`` is bf16)."""
    import torch
    from detectron2.data import DatasetMapper, build_detection_train_loader
    from detectron2.engine import DefaultTrainer
    from detectron2.evaluation import COCOEvaluator

    class StrawberryTrainer(DefaultTrainer):
        """Detectron-2's DefaultTrainer with the lab's evaluator, augmentation, writers and CPU step."""

        def __init__(self, cfg):
            super().__init__(cfg)
            if cfg.STRAWBERRY.PRECISION == "bf16":
                t = self._trainer
                self._trainer = bf16_step_class()(t.model, t.data_loader, t.optimizer)

        @classmethod
        def build_model(cls, cfg):
            register_backbones()
            model = super().build_model(cfg)
            if cfg.STRAWBERRY.CHANNELS_LAST:
                model = model.to(memory_format=torch.channels_last)
            return model

        @classmethod
        def build_evaluator(cls, cfg, dataset_name, output_folder=None):
            tasks = ["bbox"] + (["segm"] if cfg.MODEL.MASK_ON else []) + (["keypoints"] if cfg.MODEL.KEYPOINT_ON else [])
            return COCOEvaluator(
                dataset_name,
                tasks=tasks,
                output_dir=output_folder,  # periodic (val) evaluations write no files
                use_fast_impl=False,  # Detectron-2 built without its C++ COCO evaluator
                kpt_oks_sigmas=cfg.TEST.KEYPOINT_OKS_SIGMAS,
            )

        @classmethod
        def build_train_loader(cls, cfg):
            mapper = DatasetMapper(cfg, is_train=True, augmentations=build_train_augmentations(cfg))
            return build_detection_train_loader(cfg, mapper=mapper)

        def build_hooks(self):
            # Detectron-2's hooks, with the best checkpoint by val box AP50 (Detectron-2's BestCheckpointer)
            # and early stopping (STRAWBERRY.PATIENCE) right after the EvalHook that computes the metric
            from detectron2.engine import hooks

            ret = super().build_hooks()
            if self.cfg.TEST.EVAL_PERIOD > 0 and self.cfg.DATASETS.TEST:
                at = next(i for i, h in enumerate(ret) if isinstance(h, hooks.EvalHook)) + 1
                ret.insert(at, best_checkpoint_hook_class()(self.cfg.TEST.EVAL_PERIOD, self.checkpointer,
                                                            patience=int(self.cfg.STRAWBERRY.PATIENCE)))
            return ret

        def train(self):
            try:
                return super().train()
            except EarlyStop as stop:  # a BaseException: Detectron-2's loop ran its after_train hooks
                logging.getLogger(__name__).info(str(stop))
                self.stopped_early = str(stop)
                return None

        def build_writers(self):
            # Detectron-2's default_writers minus TensorboardXWriter (tensorboard is not
            # installed): console printer + OUTPUT_DIR/metrics.json
            from detectron2.utils.events import CommonMetricPrinter, JSONWriter

            return [CommonMetricPrinter(self.max_iter), JSONWriter(os.path.join(self.cfg.OUTPUT_DIR, "metrics.json"))]

    return StrawberryTrainer


def setup_torch(cfg) -> None:
    """Per-process torch settings for reproducible, fast CPU training: every RNG seeded with
    ``cfg.SEED`` (Detectron-2's ``seed_all_rng``: the weights' initialisation and, through it, the
    train sampler's order), flush denormals (a model trained from scratch runs ~2x slower without),
    ``STRAWBERRY.NUM_THREADS`` intra-op threads (0: torch's default) and deterministic algorithms
    where torch has them."""
    import torch
    from detectron2.utils.env import seed_all_rng

    seed_all_rng(int(cfg.SEED))
    torch.set_flush_denormal(True)
    if int(cfg.STRAWBERRY.NUM_THREADS) > 0:
        torch.set_num_threads(int(cfg.STRAWBERRY.NUM_THREADS))
    torch.use_deterministic_algorithms(True, warn_only=True)


def check_init_weights(model, weights_file: str | os.PathLike) -> None:
    """Raise before fine-tuning unless every tensor of ``weights_file`` (a Detectron-2 checkpoint,
    ``{"model": state_dict}``) has the shape of ``model``'s tensor of that name and every tensor of
    the model is in the file: Detectron-2's checkpointer would skip a mismatched head (another number
    of classes or key-points) with a warning and train it from scratch unnoticed.
    FileNotFoundError / ValueError name the file and the tensor."""
    import torch

    weights_file = Path(weights_file)
    if not weights_file.is_file():
        raise FileNotFoundError(f"{weights_file}: the model to fine-tune from is not there (train it first: "
                                "detection.init names a render data set whose model the pipeline trains)")
    ckpt = torch.load(weights_file, map_location="cpu", weights_only=False)
    state = ckpt.get("model", ckpt) if isinstance(ckpt, dict) else {}
    own = model.state_dict()
    for name, tensor in own.items():
        if name not in state:
            raise ValueError(f"{weights_file}: has no tensor '{name}' (a model of another backbone or head)")
        if tuple(state[name].shape) != tuple(tensor.shape):
            raise ValueError(f"{weights_file}: tensor '{name}' has shape {tuple(state[name].shape)}, this model's "
                             f"is {tuple(tensor.shape)} (another head: number of classes / key-points or head size)")


_CURVE_KEYS = ("bbox/AP50", "segm/AP50", "keypoints/AP50", "bbox/AP", "segm/AP", "keypoints/AP")


def learning_curve(history: dict, *, max_iter: int) -> list[dict]:
    """Rows {iteration, bbox/AP50, ...} of the periodic evaluations in a storage history
    ({key: [[iteration, value], ...]}), sorted by iteration: the number of iterations trained
    when each was run (Detectron-2 stores a periodic one at the 0-based step, the final one after
    the last step).

    >>> learning_curve({"bbox/AP50": [[9, 5.0], [20, 7.0]], "segm/AP50": [[9, 4.0]], "total_loss": [[9, 1.0]]},
    ...                max_iter=20)
    [{'iteration': 10, 'bbox/AP50': 5.0, 'segm/AP50': 4.0}, {'iteration': 20, 'bbox/AP50': 7.0}]
    """
    rows: dict = {}
    for key in _CURVE_KEYS:
        for it, v in history.get(key, []):
            rows.setdefault(min(int(it) + 1, int(max_iter)), {})[key] = float(v)
    return [{"iteration": it, **rows[it]} for it in sorted(rows)]


def _keep_best(trainer, cfg, *, iterations: int) -> dict:
    """Make ``model_final.pth`` the best val checkpoint (``model_best.pth``, then removed) when one was kept
    and it beat the last weights; load it into ``trainer.model``. Returns ``{"kept", "best_iteration",
    "best_val"}`` (kept: ``best`` or ``last``)."""
    from detectron2.checkpoint import DetectionCheckpointer
    from detectron2.utils import comm

    best_file = Path(cfg.OUTPUT_DIR) / "model_best.pth"
    hook = next((h for h in trainer._hooks if hasattr(h, "evals_since_best")), None)
    out = {"kept": "last", "best_iteration": iterations, "best_val": None, "metric": BEST_METRIC}
    if hook is not None and hook.best_iter is not None:
        # the storage iteration of an evaluation is its 0-based step (the final one: max_iter)
        out.update(best_val=float(hook.best_metric), best_iteration=min(int(hook.best_iter) + 1, iterations))
        if best_file.is_file() and out["best_iteration"] < iterations:
            DetectionCheckpointer(trainer.model).load(str(best_file))
            out["kept"] = "best"
    if comm.is_main_process():
        if out["kept"] == "best" or not (Path(cfg.OUTPUT_DIR) / "model_final.pth").is_file():
            trainer.checkpointer.save("model_final", iteration=out["best_iteration"])
        best_file.unlink(missing_ok=True)
    return out


def _train_worker(cfg, registrations: list, coco_root: str | None, final_eval: str | None,
                  val_results: str | None = None) -> None:
    from detectron2.evaluation import COCOEvaluator
    from detectron2.utils import comm
    from detectron2.utils.logger import setup_logger

    from ..datasets import register_coco_split, register_datasets

    setup_torch(cfg)
    register_heads()
    register_backbones()
    if coco_root:
        register_datasets(coco_root)
    for name, js, root in registrations:
        register_coco_split(name, js, root)
    if not logging.getLogger("detectron2").handlers:  # the log file: rank 0's only (others log to the console)
        setup_logger(output=cfg.OUTPUT_DIR if comm.is_main_process() else None, distributed_rank=comm.get_rank(),
                     name="detectron2")
    cls = trainer_class()
    if cfg.MODEL.WEIGHTS:  # before the trainer opens its writers: a refused start leaves no open file
        check_init_weights(cls.build_model(cfg), cfg.MODEL.WEIGHTS)
    trainer = cls(cfg)
    trainer.resume_or_load(resume=False)  # DetectionCheckpointer loads MODEL.WEIGHTS (fine-tuning)
    trainer.stopped_early = None
    trainer.train()
    iterations = int(trainer.iter) + (0 if trainer.stopped_early is None else 1)  # trained steps
    chosen = _keep_best(trainer, cfg, iterations=iterations)
    if comm.get_world_size() > 1:  # rank 0 kept the best or the last weights: every rank evaluates those
        chosen = _broadcast_kept(trainer.model, chosen)
    tasks = ["bbox"] + (["segm"] if cfg.MODEL.MASK_ON else []) + (["keypoints"] if cfg.MODEL.KEYPOINT_ON else [])
    for split, folder in ((final_eval, "inference"), (val_results, "inference_val")):
        if split:  # the kept model on the eval split (the scores) and on val (the operating point)
            test_cfg = cfg.clone()
            test_cfg.defrost()
            test_cfg.DATASETS.TEST = (split,)
            ev = COCOEvaluator(split, tasks=tasks, output_dir=os.path.join(cfg.OUTPUT_DIR, folder),
                               use_fast_impl=False, kpt_oks_sigmas=cfg.TEST.KEYPOINT_OKS_SIGMAS)
            cls.test(test_cfg, trainer.model, evaluators=[ev])
    if comm.is_main_process():
        write_json(Path(cfg.OUTPUT_DIR) / "schedule.json", {**chosen, "max_iter": int(cfg.SOLVER.MAX_ITER),
                                                            "iterations_trained": iterations,
                                                            "stopped_early": trainer.stopped_early,
                                                            "eval_period": int(cfg.TEST.EVAL_PERIOD)})
        hist = trainer.storage.history
        losses = {}
        for key in trainer.storage.histories():
            if key.startswith("loss") or key in ("total_loss", "time", "data_time", "lr") or key in _CURVE_KEYS:
                losses[key] = [[int(it), float(v)] for v, it in hist(key).values()]
        write_json(Path(cfg.OUTPUT_DIR) / "loss_history.json", losses)
        write_json(Path(cfg.OUTPUT_DIR) / "learning_curve.json", learning_curve(losses, max_iter=cfg.SOLVER.MAX_ITER))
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


def _broadcast_kept(model, chosen: dict) -> dict:
    """Rank 0's kept weights and ``chosen`` on every rank (only rank 0's hooks see the val metric)."""
    import torch.distributed as dist
    from detectron2.utils import comm

    for t in model.state_dict().values():
        dist.broadcast(t, src=0)
    return comm.all_gather(chosen)[0]


def train(cfg, *, num_processes: int | None = None, num_gpus: int | None = None, registrations: list | None = None,
          coco_root: str | os.PathLike | None = None, final_eval: str | None = None,
          val_results: str | None = None) -> Path:
    """Train ``cfg`` with Detectron-2's DefaultTrainer in ``num_processes`` processes
    (:func:`lab.detection.distributed.launch`: 1 = this process; > 1: gloo on a CPU, NCCL through
    ``detectron2.engine.launch`` on GPUs; one rank of a ``torchrun`` job when started by torchrun).
    ``num_gpus`` is the same number under its former name (``detection.num_gpus``). ``SOLVER.IMS_PER_BATCH``
    is the global batch, split over the processes; only rank 0 writes. Each worker registers the conversion stage's
    sets under ``coco_root`` (:func:`lab.datasets.register_datasets`) and the
    (name, json, image_root) triples of ``registrations`` (:func:`lab.datasets.register_coco_split`).
    ``cfg.DATASETS.TEST`` is evaluated every ``TEST.EVAL_PERIOD`` iterations (the learning curve);
    ``final_eval`` (a registered split) once after training, its COCO results written to
    OUTPUT_DIR/inference/coco_instances_results.json; ``val_results`` (a registered val split) likewise
    into OUTPUT_DIR/inference_val/ (the operating point is chosen there).
    With periodic evaluations the best val checkpoint (:data:`BEST_METRIC`) is the one kept and scored,
    and training stops early after ``STRAWBERRY.PATIENCE`` evaluations without improvement.
    Writes OUTPUT_DIR/model_final.pth, config.yaml, metrics.json (Detectron-2's log), schedule.json
    (iterations trained, the kept checkpoint), loss_history.json, learning_curve.json and losses.csv."""
    from .distributed import launch

    if num_processes is None and num_gpus is None:
        raise TypeError("train() needs num_processes (or its former name num_gpus)")
    if num_processes is not None and num_gpus is not None and int(num_processes) != int(num_gpus):
        raise ValueError(f"num_processes={num_processes} and num_gpus={num_gpus} disagree (one name is enough)")
    n = int(num_processes if num_processes is not None else num_gpus)
    Path(cfg.OUTPUT_DIR).mkdir(parents=True, exist_ok=True)
    launch(_train_worker, n, device=cfg.MODEL.DEVICE,
           args=(cfg, list(registrations or []), str(coco_root) if coco_root else None, final_eval, val_results))
    return Path(cfg.OUTPUT_DIR)
