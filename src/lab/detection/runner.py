"""The stage runner: train and evaluate one (backbone, data set) model, and the summary across models.

Paths follow the ``detection`` params: ``<models_dir>/<backbone>_<dataset>/`` (:func:`model_dir`),
``<metrics_dir>/03_detectron2_<backbone>_<dataset>.json`` (:func:`metrics_path`) and
``<metrics_dir>/03_detectron2_backbones.json`` (:func:`summary_path`, :func:`summary_metrics`).
The tables the notebook shows are built here (:func:`summary_table` and the ``*_table`` functions).
"""

from __future__ import annotations

import os
import time
import zlib
from pathlib import Path

import numpy as np

from ..io import read_json, write_json
from ..report import machine_info, machine_line
from .config import DetectionConfig, build_config, dataset_name
from .evaluate import (
    detector_metrics,
    image_depth,
    keypoint_ap,
    load_coco,
    image_truth_points,
    picking_errors,
    standard_coco,
    table3_metrics,
)
from .inference import read_rgb
from .benchmark import inference_benchmark, training_benchmark
from .export import export_for_inference, openvino_available
from .train import train

__all__ = [
    "model_dir",
    "metrics_path",
    "summary_path",
    "eval_camera",
    "evaluation_metrics",
    "train_and_evaluate",
    "probe_step_s",
    "val_split_file",
    "operating_point",
    "link_against_scratch",
    "benchmarked_models",
    "train_pictures",
    "skipped_model_metrics",
    "HOW_TO_ENABLE_REAL",
]

_SUMMARY = "03_detectron2_backbones.json"


def model_dir(cfg: DetectionConfig) -> Path:
    """``<models_dir>/<backbone>_<dataset>``: the trained model of ``cfg.backbone`` on ``cfg.dataset``."""
    return Path(cfg.models_dir) / f"{cfg.backbone}_{cfg.dataset}"


def metrics_path(cfg: DetectionConfig) -> Path:
    """``<metrics_dir>/03_detectron2_<backbone>_<dataset>.json``: one model's metrics."""
    return Path(cfg.metrics_dir) / f"03_detectron2_{cfg.backbone}_{cfg.dataset}.json"


def summary_path(cfg: DetectionConfig) -> Path:
    """``<metrics_dir>/03_detectron2_backbones.json``: the summary across models."""
    return Path(cfg.metrics_dir) / _SUMMARY


def eval_camera(coco_gt, *, image_root) -> dict:
    """Intrinsics of the evaluated images (``fx fy cx cy width height``): the first image with a
    depth + camera (:func:`~lab.detection.evaluate.image_depth`); else only its size (fx ... None)."""
    ims = sorted(coco_gt.imgs.values(), key=lambda im: im["id"])
    for im in ims:
        dk = image_depth(im, root=image_root)
        if dk is not None:
            K, (w, h) = dk[1].K, dk[1].image_size
            return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                    "width": int(w), "height": int(h)}
    im = ims[0] if ims else {}
    return {"fx": None, "fy": None, "cx": None, "cy": None, "width": im.get("width"), "height": im.get("height")}


def evaluation_metrics(coco_gt, results: list, cfg: DetectionConfig, *, image_root, oks_sigmas) -> dict:
    """Every score of one model on one COCO split, from its COCO ``results``: ``table3`` (P1),
    ``coco`` (standard AP with ``oks_sigmas``), ``p2`` (precision / recall / box mAP),
    ``picking`` (error summary per group), ``picking_rows`` (per matched berry) and ``camera``
    (:func:`eval_camera`). The detection stage and ``python -m lab evaluate`` both call this."""
    image_root = Path(image_root)
    pick = picking_errors(coco_gt, results, match_iou=cfg.match_iou, half_window=cfg.picking.depth_half_window_px,
                          margin_ratio=cfg.picking.depth_margin_ratio, quantiles=cfg.picking.depth_quantiles,
                          axis_offset_ratio=cfg.picking.depth_axis_offset_ratio,
                          depth_lookup=lambda im: image_depth(im, root=image_root),
                          truth_lookup=lambda im: image_truth_points(im, root=image_root))
    p2 = detector_metrics(coco_gt, results, score_thresh=cfg.score_thresh, match_iou=cfg.match_iou)
    return {
        "table3": table3_metrics(coco_gt, results, iou_thrs=cfg.iou_thrs, kpt_sigmas_avg=cfg.kpt_sigmas_avg),
        "coco": standard_coco(coco_gt, results, oks_sigmas=oks_sigmas),
        # key-point AP per class at the Table III thresholds with COCO-style per-key-point sigmas
        "coco_sigmas": {"keypoints": keypoint_ap(coco_gt, results, iou_thrs=cfg.iou_thrs, sigmas=oks_sigmas)},
        "box_map50": p2["all"]["map50"],
        "p2": p2,
        "picking": pick["summary"],
        "picking_rows": pick["rows"],
        "camera": eval_camera(coco_gt, image_root=image_root),
    }


#: how a user turns the real-picture trainings on (written into every skipped metrics file)
HOW_TO_ENABLE_REAL = ("set convert.sdi_root in params.yaml to a StrawDI_Db1 root holding <split>/img/*.png and "
                      "<split>/label/*.png (train, val, test) and run dvc repro: the conversion writes "
                      "data/coco/sdi/<split>.json with label-mask truth and the real-picture trainings run")


def benchmarked_models(cfg: DetectionConfig) -> tuple[str, ...]:
    """The models whose training step is timed on every compute path: the targets' model and the robot's
    (``detection.targets.model`` / ``robot_model``); the others record ``benchmark.skipped``."""
    return (cfg.targets.model, cfg.targets.robot_model)


def train_pictures(coco_json: str | os.PathLike) -> int:
    """How many images of a COCO split the conversion found on disk (``image_available`` not false).

    >>> import json, tempfile; f = Path(tempfile.mkdtemp()) / "train.json"
    >>> _ = f.write_text(json.dumps({"images": [{"id": 1}, {"id": 2, "image_available": False}]}))
    >>> train_pictures(f), train_pictures(f.parent / "absent.json")
    (1, 0)
    """
    p = Path(coco_json)
    if not p.is_file():
        return 0
    return sum(1 for im in read_json(p).get("images", []) if im.get("image_available", True))


def skipped_model_metrics(cfg: DetectionConfig, reason: str) -> dict:
    """A model's metrics file when its data set has no training pictures: ``skipped`` true, the reason
    and how to turn it on (:data:`HOW_TO_ENABLE_REAL`)."""
    return {"backbone": cfg.backbone, "dataset": cfg.dataset, "init": cfg.init, "profile": cfg.profile,
            "skipped": True, "reason": reason, "how_to_enable": HOW_TO_ENABLE_REAL}


def probe_step_s(d2cfg, *, registrations: list, coco_root: str | None, n_steps: int = 4, warmup: int = 2) -> float:
    """Median seconds of one training step of ``d2cfg`` on this machine (its own compute path and data),
    measured on a throw-away trainer (:func:`lab.detection.benchmark.step_times`) before a budget schedule
    is set: the weights and the data order of the real training are seeded anew, so the probe changes nothing."""
    from .benchmark import build_trainers, close_trainers, step_times

    probe = d2cfg.clone()
    probe.defrost()
    probe.OUTPUT_DIR = str(Path(d2cfg.OUTPUT_DIR) / "step_probe")
    probe.MODEL.WEIGHTS = d2cfg.MODEL.WEIGHTS
    probe.SOLVER.MAX_ITER, probe.SOLVER.STEPS, probe.TEST.EVAL_PERIOD = 10 ** 6, (), 0
    probe.DATASETS.TEST = ()
    probe.freeze()
    trainers = build_trainers({"probe": probe}, registrations=registrations, coco_root=coco_root)
    try:
        times = step_times(trainers, n_steps=n_steps, warmup=warmup, progress=False)["probe"]
    finally:
        close_trainers(trainers)
        import shutil

        shutil.rmtree(probe.OUTPUT_DIR, ignore_errors=True)
    return float(np.median(times))


def val_split_file(cfg: DetectionConfig, *, train_file: Path, out_dir: Path, seed: int) -> tuple[Path, Path, dict]:
    """The val split of one training: ``(val_json, train_json, note)``. ``<coco_root>/<dataset>/<val_split>.json``
    when it holds pictures (its first ``val_max_images`` with a cap); else a seeded slice of the train split held
    out (:func:`lab.detection.operating.heldout_val_ids`: written to ``out_dir``, and the rest is the train
    split). ``note``: ``{"source", "n_images", ...}`` for the metrics."""
    from ..datasets import write_coco_subset
    from .operating import heldout_val_ids

    prof = cfg.profiles[cfg.profile]
    val_file = Path(cfg.coco_root) / cfg.dataset / f"{cfg.val_split}.json"
    if train_pictures(val_file) > 0:
        ims = sorted(im["id"] for im in read_json(val_file)["images"] if im.get("image_available", True))
        cap = int(prof.val_max_images)
        if cap and cap < len(ims):
            val_file = write_coco_subset(val_file, ims[:cap], out_dir / f"val_first{cap}.json")
            ims = ims[:cap]
        return val_file, train_file, {"source": f"{cfg.val_split} split", "n_images": len(ims)}
    ids = [im["id"] for im in read_json(train_file)["images"] if im.get("image_available", True)]
    held = heldout_val_ids(ids, fraction=0.1, seed=seed, min_images=min(5, max(len(ids) - 1, 1)))
    rest = sorted(set(ids) - set(held))
    val = write_coco_subset(train_file, held, out_dir / "val_heldout.json")
    train = write_coco_subset(train_file, rest, out_dir / "train_minus_heldout.json")
    return val, train, {"source": f"held out of {cfg.train_split} (seed {seed}): {val_file} has no pictures",
                        "n_images": len(held), "image_ids": sorted(held)}


def operating_point(val_json: Path, val_results_file: Path, *, match_iou: float) -> dict:
    """The score threshold chosen on val (the pluckable F1 maximum, :func:`lab.detection.operating.choose_score_threshold`)
    from the kept model's val predictions; None threshold without predictions."""
    from .operating import choose_score_threshold

    results = read_json(val_results_file) if val_results_file.is_file() else []
    return choose_score_threshold(load_coco(val_json), results, match_iou=match_iou)


def train_and_evaluate(cfg: DetectionConfig, *, overrides: dict | None = None, train_json: str | os.PathLike | None = None,
                       eval_json: str | os.PathLike | None = None, out_dir: str | os.PathLike | None = None,
                       metrics_file: str | os.PathLike | None = None, benchmark: bool | None = None,
                       timing: bool = True) -> dict:
    """Train ``cfg.backbone`` on ``cfg.dataset`` with ``cfg.profile``, evaluate it, write its products.

    The schedule is :func:`lab.detection.config.schedule`'s: epochs over the train pictures, a training-time
    budget (iterations = budget / the step measured here, :func:`probe_step_s`) or fixed iterations;
    ``eval_points`` val evaluations (:func:`val_split_file`) give the learning curve, keep the best checkpoint
    and stop early (``patience``). The score threshold of P2's precision / recall is chosen on val
    (:func:`operating_point`) and applied to the eval split (``p2_operating``); ``p2`` stays at
    ``detection.score_thresh`` (P1 / P2's 0.5) for comparability.

    Writes :func:`model_dir` (model_final.pth, config.yaml, schedule.json, operating_point.json, metrics.json
    with Detectron-2's losses, loss_history.json, losses.csv, picking_errors.json,
    inference/coco_instances_results.json) and :func:`metrics_path` (plain numbers: Table III, COCO AP, P2's
    view, picking errors, schedule, benchmark). COCO ``file_name`` is relative to each file's image root.
    ``cfg.init`` other than scratch starts from the model ``<models_dir>/<backbone>_<init>``.
    A train split with no pictures on disk (:func:`train_pictures`: the real ``sdi`` set without
    ``convert.sdi_root``) trains nothing: the metrics file says ``skipped`` and why
    (:func:`skipped_model_metrics`), the model folder holds ``skipped.json``.
    train_json : a subset of the train split (the data-efficiency curve) instead of ``<split>.json``;
    eval_json : the split scored instead of ``<eval_split>.json`` (stage 06: the real pictures the renders never saw);
    out_dir / metrics_file : instead of :func:`model_dir` / :func:`metrics_path`; benchmark : time the
    training step on every compute path (None: only the models of :func:`benchmarked_models`); timing : export
    the backbone and time inference (False: the curve's points, whose timings no table shows);
    overrides : Detectron-2 keys merged last (a ``SOLVER.MAX_ITER`` there fixes the schedule).
    Returns the metrics dict.
    """
    from ..datasets import coco_image_root, write_coco_subset
    from ..schema import UNKNOWN_CLASS, coco_unknown_category
    from .config import schedule

    backbone, dataset = cfg.backbone, cfg.dataset
    coco_root = Path(cfg.coco_root)
    out_dir = Path(out_dir) if out_dir else model_dir(cfg)
    metrics_file = Path(metrics_file) if metrics_file else metrics_path(cfg)
    name = f"{backbone}_{dataset}"
    if benchmark is None:
        benchmark = name in benchmarked_models(cfg)
    train_file = Path(train_json) if train_json else coco_root / dataset / f"{cfg.train_split}.json"
    if train_pictures(train_file) == 0:
        m = skipped_model_metrics(cfg, f"{train_file}: no training pictures on disk" if train_file.is_file() else
                                  f"{train_file} not found")
        out_dir.mkdir(parents=True, exist_ok=True)
        write_json(out_dir / "skipped.json", m)
        write_json(metrics_file, m)
        return m
    unknown = [a for a in read_json(train_file)["annotations"] if a.get("category_id") == coco_unknown_category()["id"]]
    if unknown:
        raise ValueError(f"{train_file}: {len(unknown)} berries of no class ({UNKNOWN_CLASS}: a split converted from "
                         "label PNGs without key-point JSONs) cannot train a pluckable / unpluckable detector; put P1's "
                         "key-point JSONs beside the pictures (data/raw/sdi_keypoints/README.md) and convert again")
    eval_json = Path(eval_json) if eval_json else coco_root / dataset / f"{cfg.eval_split}.json"
    eval_coco = str(eval_json)
    if not eval_json.is_file():
        raise FileNotFoundError(f"{eval_json}: COCO {cfg.eval_split} split of {dataset} not found (run the conversion stage)")
    out_dir.mkdir(parents=True, exist_ok=True)
    prof = cfg.profiles[cfg.profile]
    overrides = dict(overrides or {})
    val_json, train_file, val_note = val_split_file(cfg, train_file=train_file, out_dir=out_dir, seed=int(cfg.seed))
    if cfg.eval_max_images:
        ims = sorted(im["id"] for im in read_json(eval_json)["images"])[: int(cfg.eval_max_images)]
        eval_json = write_coco_subset(eval_json, ims, out_dir / f"eval_gt_{cfg.eval_split}.json")
    # every split registered under its own name, relative to its own image root (a real root lies elsewhere)
    train_name, val_name, eval_name = (f"{dataset_name(dataset, split)}_{f.stem}_{zlib.crc32(str(f).encode()):08x}"
                                       for split, f in ((cfg.train_split, train_file), (cfg.val_split, val_json),
                                                        (cfg.eval_split, eval_json)))
    regs = [(n, str(f), str(coco_image_root(f))) for n, f in ((train_name, train_file), (val_name, val_json),
                                                              (eval_name, eval_json))]
    n_train = train_pictures(train_file)
    probe_cfg = build_config(backbone, cfg, dataset=dataset, overrides={**overrides, "DATASETS.TRAIN": (train_name,)},
                             output_dir=out_dir)
    step_s = None
    if "SOLVER.MAX_ITER" in overrides:
        sch = {"source": "override", "max_iter": int(overrides["SOLVER.MAX_ITER"]),
               "steps": tuple(overrides.get("SOLVER.STEPS", probe_cfg.SOLVER.STEPS)),
               "eval_period": int(overrides.get("TEST.EVAL_PERIOD", probe_cfg.TEST.EVAL_PERIOD))}
    else:
        sch = schedule(prof, backbone=backbone, dataset=dataset, n_train=n_train,
                       ims_per_batch=int(probe_cfg.SOLVER.IMS_PER_BATCH))
        if sch["source"] == "budget":
            step_s = probe_step_s(probe_cfg, registrations=regs, coco_root=None)
            sch = schedule(prof, backbone=backbone, dataset=dataset, n_train=n_train, step_s=step_s,
                           ims_per_batch=int(probe_cfg.SOLVER.IMS_PER_BATCH))
    curve = sch["eval_period"] > 0
    overrides.update({"DATASETS.TRAIN": (train_name,), "DATASETS.TEST": (val_name,) if curve else (),
                      "SOLVER.MAX_ITER": sch["max_iter"], "SOLVER.STEPS": tuple(sch["steps"]),
                      "TEST.EVAL_PERIOD": sch["eval_period"]})
    d2cfg = build_config(backbone, cfg, dataset=dataset, overrides=overrides, output_dir=out_dir)
    t0 = time.perf_counter()
    train(d2cfg, registrations=regs, coco_root=None, num_processes=cfg.num_processes, final_eval=eval_name, val_results=val_name)
    wall = time.perf_counter() - t0  # includes the periodic and the final evaluations
    kept = read_json(out_dir / "schedule.json")
    op = operating_point(val_json, out_dir / "inference_val" / "coco_instances_results.json", match_iou=cfg.match_iou)
    # the robot's threshold (robot.min_score: null): the val-chosen one, else P1 / P2's fixed score_thresh
    op.update(split=val_note["source"], n_val_images=val_note["n_images"],
              robot_threshold=op["threshold"] if op.get("threshold") is not None else float(cfg.score_thresh),
              robot_threshold_source="val" if op.get("threshold") is not None else
              f"detection.score_thresh (no threshold on val: {op.get('reason', 'no match')})")
    write_json(out_dir / "operating_point.json", op)

    coco_gt = load_coco(eval_json)
    image_root = coco_image_root(eval_json)
    res_file = out_dir / "inference" / "coco_instances_results.json"
    results = read_json(res_file) if res_file.is_file() else []
    hist = read_json(out_dir / "loss_history.json")
    times = [v for _, v in hist.get("time", [])]
    skip = f"not timed: only {' and '.join(benchmarked_models(cfg))} (detection.targets) are"
    bench = training_benchmark(d2cfg, baseline_opts=dict(cfg.benchmark.baseline_opts), n_steps=int(cfg.benchmark.steps),
                               warmup=int(cfg.benchmark.warmup), registrations=regs,
                               coco_root=None) if benchmark else {"skipped": skip}

    # the backbone exported for CPU inference (lab serve / lab evaluate use it where it measured faster), then
    # the forward pass of the PyTorch predictor and of the exported one, image by image, side by side
    imgs = sorted(coco_gt.imgs.values(), key=lambda im: im["id"])[: max(int(cfg.bench_images), 1)] if timing else []
    from ..datasets import resolve_image

    frames = [read_rgb(resolve_image(im, image_root=image_root)) for im in imgs]
    export_s = None
    if timing and openvino_available():
        t = time.perf_counter()
        export_for_inference(out_dir, frames[0], images=frames)
        export_s = time.perf_counter() - t
    infer = (inference_benchmark(out_dir, frames) if timing else
             {"forward_ms": None, "exported_ms": None, "exported_speedup": None, "infer_ms_per_image": None,
              "chosen": None, "choice_reason": "not timed (a curve point)"})
    step_med = float(np.median(times)) if times else wall / max(int(kept["iterations_trained"]), 1)
    lc = read_json(out_dir / "learning_curve.json")
    for row in lc:  # the training time each point had: its iterations at the median step
        row["train_s"] = row["iteration"] * step_med
    write_json(out_dir / "learning_curve.json", lc)  # dvc plots: AP against iterations / training seconds
    scores = evaluation_metrics(coco_gt, results, cfg, image_root=image_root, oks_sigmas=d2cfg.TEST.KEYPOINT_OKS_SIGMAS)
    thr = op.get("threshold")
    p2_op = (detector_metrics(coco_gt, results, score_thresh=float(thr), match_iou=cfg.match_iou)["all"]
             if thr is not None else {})
    metrics = {
        "backbone": backbone,
        "dataset": dataset,
        "profile": cfg.profile,
        "max_iter": int(kept["iterations_trained"]),
        "schedule": {**sch, "steps": list(sch["steps"]), "budget_s": prof.budget_s.get(dataset),
                     "epochs": prof.epochs.get(dataset), "probe_step_s": step_s, **kept},
        "input_min_size_train": list(d2cfg.INPUT.MIN_SIZE_TRAIN),
        "n_eval_images": len(coco_gt.imgs),
        "eval_coco": eval_coco,
        **scores,
        "operating_point": op,
        # P2's precision / recall of the eval split at the val-chosen threshold (p2: at detection.score_thresh)
        "p2_operating": {"threshold": thr, "precision": p2_op.get("pluckable_precision"),
                         "recall": p2_op.get("pluckable_recall"), "source": op["split"]},
        "val": val_note,
        "learning_curve": lc,
        "init": cfg.init,
        "n_train_images": n_train,
        "benchmark": {
            **({k: bench[k] for k in ("speedup_vs_fp32", "speedup_bf16", "step_s", "precision", "channels_last",
                                      "isa", "path", "faster_path", "components")} if benchmark else bench),
            "isa": bench.get("isa") or _isa(),
            "path": bench.get("path") or _path(d2cfg),
            # Detectron-2's IterationTimer skips the first 3 iterations; shorter runs: wall / iterations
            "train_s_per_iter": step_med,
            "train_s_per_iter_source": "median iteration time" if times else "training wall time / iterations",
            "train_wall_s": wall,
            "forward_ms": infer["forward_ms"],          # PyTorch predictor, per image (resize + model + post-processing)
            "exported_ms": infer["exported_ms"],        # the same with the OpenVINO backbone (None: no export)
            "exported_speedup": infer["exported_speedup"],
            "export_s": export_s,
            "infer_ms_per_image": infer.get("infer_ms_per_image"),   # the path exported="auto" runs
            "export_chosen": infer.get("chosen"),              # pytorch or openvino-<precision>, measured here
            "export_reason": infer.get("choice_reason"),
            "device": machine_line(),
        },
        "final_total_loss": hist["total_loss"][-1][1] if hist.get("total_loss") else float("nan"),
        "machine": machine_info(),
    }
    write_json(out_dir / "picking_errors.json", metrics.pop("picking_rows"))
    write_json(metrics_file, metrics)
    return metrics


def link_against_scratch(cfg: DetectionConfig, metrics: dict) -> dict:
    """What a link of the pretraining chain is worth: the same model (``cfg``, started from ``cfg.init``) trained
    from scratch on the same schedule (the budget, epochs or iterations of its data set), into
    ``<model_dir>/scratch_twin`` (metrics ``<model_dir>/scratch_twin.json``, no benchmark, no export), and the two
    side by side: ``{"init", "from_init", "scratch", "gain"}`` per score (box mAP@0.5, segm / key-point AP50
    pluckable), ``iterations`` of each. Written into the model's metrics file under ``link``."""
    import dataclasses

    out = model_dir(cfg)
    twin = train_and_evaluate(dataclasses.replace(cfg, init="scratch"), out_dir=out / "scratch_twin",
                              metrics_file=out / "scratch_twin.json", benchmark=False, timing=False)
    keys = {"box_map50": ("box_map50",), "segm.pluckable.AP50": ("table3", "segm", "pluckable", "AP50"),
            "keypoints.pluckable.AP50": ("table3", "keypoints", "pluckable", "AP50")}

    def at(m, path):
        for k in path:
            m = (m or {}).get(k)
        return None if m is None else float(m)

    link = {"init": cfg.init, "iterations": {"from_init": metrics.get("max_iter"), "scratch": twin.get("max_iter")},
            **{name: {"from_init": at(metrics, p), "scratch": at(twin, p),
                      "gain": None if at(metrics, p) is None or at(twin, p) is None else at(metrics, p) - at(twin, p)}
               for name, p in keys.items()}}
    metrics["link"] = link
    write_json(metrics_path(cfg), metrics)
    return link


def _isa() -> str:
    from .train import cpu_isa

    return cpu_isa()


def _path(d2cfg) -> str:
    from .train import compute_path

    return compute_path(d2cfg.STRAWBERRY.PRECISION, bool(d2cfg.STRAWBERRY.CHANNELS_LAST))
