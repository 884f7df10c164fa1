"""The stage runner: train and evaluate one (backbone, data set) model, and the summary across models.

Paths follow the ``detection`` params: ``<models_dir>/<backbone>_<dataset>/`` (:func:`model_dir`),
``<metrics_dir>/03_detectron2_<backbone>_<dataset>.json`` (:func:`metrics_path`) and
``<metrics_dir>/03_detectron2_backbones.json`` (:func:`summary_path`, :func:`summary_metrics`).
The tables the notebook shows are built here (:func:`summary_table` and the ``*_table`` functions).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from ..io import get_path, read_json, write_json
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
    "benchmarked_models",
    "train_pictures",
    "skipped_model_metrics",
    "HOW_TO_ENABLE_REAL",
    "collect_models",
    "summary_metrics",
    "summary_table",
    "table3_pivot",
    "paper_table3",
    "coco_table",
    "p2_table",
    "picking_table",
    "benchmark_table",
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


def _filtered_gt(json_file: Path, out: Path, max_images: int) -> Path:
    d = read_json(json_file)
    keep = {im["id"] for im in sorted(d["images"], key=lambda im: im["id"])[:max_images]}
    d["images"] = [im for im in d["images"] if im["id"] in keep]
    d["annotations"] = [a for a in d["annotations"] if a["image_id"] in keep]
    write_json(out, d)
    return out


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


def train_and_evaluate(cfg: DetectionConfig, *, image_root: str | os.PathLike | None = None,
                       overrides: dict | None = None, train_json: str | os.PathLike | None = None,
                       out_dir: str | os.PathLike | None = None, metrics_file: str | os.PathLike | None = None,
                       benchmark: bool | None = None) -> dict:
    """Train ``cfg.backbone`` on ``cfg.dataset`` with ``cfg.profile``, evaluate it, write its products.

    Writes :func:`model_dir` (model_final.pth, config.yaml, metrics.json with Detectron-2's
    losses, loss_history.json, losses.csv, picking_errors.json, inference/coco_instances_results.json)
    and :func:`metrics_path` (plain numbers: Table III, COCO AP, P2's view, picking errors,
    benchmark). COCO ``file_name`` is relative to ``image_root`` (None: the project root).
    ``cfg.init`` other than scratch starts from the render model ``<models_dir>/<backbone>_<init>``.
    A train split with no pictures on disk (:func:`train_pictures`: the real ``sdi`` set without
    ``convert.sdi_root``) trains nothing: the metrics file says ``skipped`` and why
    (:func:`skipped_model_metrics`), the model folder holds ``skipped.json``.
    train_json : a subset of the train split (the data-efficiency curve) instead of ``<split>.json``;
    out_dir / metrics_file : instead of :func:`model_dir` / :func:`metrics_path`; benchmark : time the
    training step on every compute path (None: only the models of :func:`benchmarked_models`).
    Returns the metrics dict.
    """
    from ..config import project_root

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
    curve = cfg.profiles[cfg.profile].eval_period > 0 and not (overrides or {}).get("TEST.EVAL_PERIOD", 1) == 0
    splits = dict.fromkeys((cfg.train_split, *([cfg.val_split] if curve else []), cfg.eval_split))
    jsons = {s: coco_root / dataset / f"{s}.json" for s in splits}
    jsons[cfg.train_split] = train_file
    for s, p in jsons.items():
        if not p.is_file():
            raise FileNotFoundError(f"{p}: COCO {s} split of {dataset} not found (run the conversion stage)")
    image_root = Path(image_root) if image_root else project_root()
    out_dir.mkdir(parents=True, exist_ok=True)
    if train_json:  # a subset: its own catalog name
        overrides = {**(overrides or {}), "DATASETS.TRAIN": (f"{dataset_name(dataset, cfg.train_split)}_{train_file.stem}",)}
    eval_json = jsons[cfg.eval_split]
    eval_name = dataset_name(dataset, cfg.eval_split)
    if cfg.eval_max_images:
        eval_json = _filtered_gt(eval_json, out_dir / f"eval_gt_{cfg.eval_split}.json", int(cfg.eval_max_images))
        eval_name = f"{eval_name}_first{int(cfg.eval_max_images)}"
    # the conversion stage's sets (with meta.json) through lab.datasets.register_datasets;
    # anything else (a hand-made set, the eval subset) through lab.datasets.register_coco_split
    lab_sets = str(coco_root) if (coco_root / dataset / "meta.json").is_file() else None
    regs = [] if lab_sets else [(dataset_name(dataset, s), str(jsons[s]), str(image_root))
                                for s in splits if s != cfg.eval_split]
    if train_json:  # its file_name relative to its own info.image_root (lab.datasets.coco_image_root)
        from ..datasets import coco_image_root

        regs.append((overrides["DATASETS.TRAIN"][0], str(train_file), str(coco_image_root(train_file))))
    if cfg.eval_max_images or not lab_sets:
        regs.append((eval_name, str(eval_json), str(image_root)))
    d2cfg = build_config(backbone, cfg, dataset=dataset, overrides=overrides, output_dir=out_dir)
    t0 = time.perf_counter()
    train(d2cfg, registrations=regs, coco_root=lab_sets, num_gpus=cfg.num_gpus, final_eval=eval_name)
    wall = time.perf_counter() - t0  # includes the periodic and the final evaluations

    coco_gt = load_coco(eval_json)
    res_file = out_dir / "inference" / "coco_instances_results.json"
    results = read_json(res_file) if res_file.is_file() else []
    hist = read_json(out_dir / "loss_history.json")
    times = [v for _, v in hist.get("time", [])]
    skip = f"not timed: only {' and '.join(benchmarked_models(cfg))} (detection.targets) are"
    bench = training_benchmark(d2cfg, baseline_opts=dict(cfg.benchmark.baseline_opts), n_steps=int(cfg.benchmark.steps),
                               warmup=int(cfg.benchmark.warmup), registrations=regs,
                               coco_root=lab_sets) if benchmark else {"skipped": skip}

    # the backbone exported for CPU inference (lab serve / lab evaluate use it), then the forward
    # pass of the PyTorch predictor and of the exported one, image by image, side by side
    imgs = sorted(coco_gt.imgs.values(), key=lambda im: im["id"])[: max(int(cfg.bench_images), 1)]
    frames = [read_rgb(image_root / im["file_name"]) for im in imgs]
    export_s = None
    if openvino_available():
        t = time.perf_counter()
        export_for_inference(out_dir, frames[0])
        export_s = time.perf_counter() - t
    infer = inference_benchmark(out_dir, frames)

    metrics = {
        "backbone": backbone,
        "dataset": dataset,
        "profile": cfg.profile,
        "max_iter": d2cfg.SOLVER.MAX_ITER,
        "input_min_size_train": list(d2cfg.INPUT.MIN_SIZE_TRAIN),
        "n_eval_images": len(coco_gt.imgs),
        **evaluation_metrics(coco_gt, results, cfg, image_root=image_root, oks_sigmas=d2cfg.TEST.KEYPOINT_OKS_SIGMAS),
        "learning_curve": read_json(out_dir / "learning_curve.json"),
        "init": cfg.init,
        "n_train_images": train_pictures(train_file),
        "benchmark": {
            **({k: bench[k] for k in ("speedup_vs_fp32", "speedup_bf16", "step_s", "precision", "channels_last",
                                      "isa", "path", "faster_path", "components")} if benchmark else bench),
            # Detectron-2's IterationTimer skips the first 3 iterations; shorter runs: wall / iterations
            "train_s_per_iter": float(np.median(times)) if times else wall / max(d2cfg.SOLVER.MAX_ITER, 1),
            "train_s_per_iter_source": "median iteration time" if times else "training wall time / iterations",
            "train_wall_s": wall,
            "forward_ms": infer["forward_ms"],          # PyTorch predictor, per image (resize + model + post-processing)
            "exported_ms": infer["exported_ms"],        # the same with the OpenVINO backbone (None: no export)
            "exported_speedup": infer["exported_speedup"],
            "export_s": export_s,
            "infer_ms_per_image": infer["exported_ms"] or infer["forward_ms"],  # what lab serve / evaluate run
            "device": machine_line(),
        },
        "final_total_loss": hist["total_loss"][-1][1] if hist.get("total_loss") else float("nan"),
        "machine": machine_info(),
    }
    write_json(out_dir / "picking_errors.json", metrics.pop("picking_rows"))
    write_json(metrics_file, metrics)
    return metrics


# --------------------------------------------------------------------------- summary across models
def collect_models(cfg: DetectionConfig) -> list[dict]:
    """Every model's metrics in ``cfg.metrics_dir`` (``03_detectron2_<backbone>_<dataset>.json``), sorted by name."""
    ms = [read_json(p) for p in sorted(Path(cfg.metrics_dir).glob("03_detectron2_*_*.json")) if p.name != _SUMMARY]
    return [m for m in ms if not m.get("skipped")]  # a real-picture model without pictures trained nothing


def summary_metrics(models: list[dict], *, serve: dict | None = None) -> dict:
    """The content of ``03_detectron2_backbones.json``: per ``<backbone>_<dataset>`` the profile,
    Table III, box mAP@0.5, pluckable key-point AP50 (P1's averaged OKS and COCO's sigmas), P2's
    precision / recall, the median picking-point error (px) and the benchmark; ``train_total_s``
    (every model's training + evaluation wall time); ``serve_benchmark`` (:func:`serve_summary`) when given.

    >>> m = {"backbone": "X101", "dataset": "dataset1", "profile": "cpu",
    ...      "p2": {"all": {"map50": 1.0, "pluckable_precision": 0.5, "pluckable_recall": 0.25}},
    ...      "picking": {"pluckable": {"pick_err_px_median": 4.0}},
    ...      "table3": {"keypoints": {"pluckable": {"AP50": 2.0}}}, "benchmark": {"train_wall_s": 3.0}}
    >>> s = summary_metrics([m])
    >>> s["models"]["X101_dataset1"]["pluckable_kpt_AP50"], s["models"]["X101_dataset1"]["p2"], s["train_total_s"]
    (2.0, {'precision': 0.5, 'recall': 0.25}, 3.0)
    """
    return {"models": {f'{x["backbone"]}_{x["dataset"]}': {
        "profile": x["profile"], "table3": x["table3"], "map50": x["p2"]["all"]["map50"],
        "box_map50": x["p2"]["all"]["map50"],
        "pluckable_kpt_AP50": x["table3"]["keypoints"]["pluckable"]["AP50"],
        "coco_sigmas": {"keypoints": {"pluckable": {"AP50": get_path(x, "coco_sigmas.keypoints.pluckable.AP50")}}},
        "p2": {"precision": x["p2"]["all"]["pluckable_precision"], "recall": x["p2"]["all"]["pluckable_recall"]},
        "picking": {"median_px": x["picking"]["pluckable"]["pick_err_px_median"]},
        "benchmark": {k: v for k, v in x["benchmark"].items() if k != "components"},
    } for x in models}, "train_total_s": float(sum(x["benchmark"]["train_wall_s"] for x in models)),
        **({"serve_benchmark": serve} if serve is not None else {})}


def summary_table(metrics: list[dict]):
    """Table III across models (pandas DataFrame): one row per (backbone, data set, task, class)
    with AP50 / AP70 / AP90 (%)."""
    import pandas as pd

    rows = []
    for m in metrics:
        for task, per in m["table3"].items():
            for cls, aps in per.items():
                rows.append({"dataset": m["dataset"], "backbone": m["backbone"], "task": task, "class": cls, **aps})
    return pd.DataFrame(rows)


def table3_pivot(metrics: list[dict]):
    """Table III in P1's layout: rows (dataset, backbone), columns (task, class, AP@)."""
    t3 = summary_table(metrics)
    table = t3.pivot_table(index=["dataset", "backbone"], columns=["task", "class"], values=["AP50", "AP70", "AP90"])
    return table.reorder_levels([1, 2, 0], axis=1).sort_index(axis=1)


def paper_table3(metrics: list[dict]):
    """P1's published Table III (:data:`lab.papers.P1_TABLE3`) beside the lab's, per (dataset, backbone,
    task, class): columns ``lab AP50`` ... and ``P1 AP50`` ... (NaN where P1 has no such row)."""
    import pandas as pd

    from ..papers import table3_rows

    lab = summary_table(metrics)
    if lab.empty:
        return lab
    lab = lab.assign(task=lab["task"].replace({"keypoints": "kp"}))
    p1 = pd.DataFrame([{"dataset": ds, **r} for ds in sorted(set(lab["dataset"])) for r in table3_rows(ds)])
    keys = ["dataset", "backbone", "task", "class"]
    aps = ["AP50", "AP70", "AP90"]
    out = lab.set_index(keys)[aps].add_prefix("lab ")
    if not p1.empty:
        out = out.join(p1.set_index(keys)[aps].add_prefix("P1 "), how="left")
    return out


def coco_table(metrics: list[dict]):
    """Standard COCO AP / AP50 / AP75 (%) per model and task, rows (dataset, backbone)."""
    import pandas as pd

    return pd.DataFrame([{"dataset": x["dataset"], "backbone": x["backbone"],
                          **{f"{task} {k}": v for task, d in x["coco"].items() for k, v in d.items()}}
                         for x in metrics]).set_index(["dataset", "backbone"])


def p2_table(metrics: list[dict]):
    """P2's detector view per model and illumination (all, normal, low, high)."""
    import pandas as pd

    rows = []
    for x in metrics:
        for light, d in [("all", x["p2"]["all"]), *x["p2"]["illumination"].items()]:
            rows.append({"dataset": x["dataset"], "backbone": x["backbone"], "illumination": light,
                         **{k: d[k] for k in ("n_images", "pluckable_precision", "pluckable_recall", "map50", "map50_95")}})
    return pd.DataFrame(rows).set_index(["dataset", "backbone", "illumination"])


def picking_table(metrics: list[dict]):
    """Picking-point and orientation errors per model and group (all, class, visibility)."""
    import pandas as pd

    rows = [{"dataset": x["dataset"], "backbone": x["backbone"], "group": g, **d}
            for x in metrics for g, d in x["picking"].items()]
    return pd.DataFrame(rows).set_index(["dataset", "backbone", "group"])


def benchmark_table(metrics: list[dict]):
    """Schedule and timings per model (the machine named)."""
    import pandas as pd

    rows = []
    for x in metrics:
        b = x["benchmark"]
        rows.append({"dataset": x["dataset"], "backbone": x["backbone"], "profile": x["profile"],
                     "iterations": x["max_iter"], "input px": x["input_min_size_train"][0],
                     "isa": b.get("isa"), "path": b.get("path"), "faster path": b.get("faster_path"),
                     **{f"step s ({k})": v for k, v in b.get("step_s", {}).items()},
                     "speed-up vs baseline": b.get("speedup_vs_fp32"), "bf16 speed-up": b.get("speedup_bf16"),
                     **{k: b[k] for k in ("train_s_per_iter", "train_wall_s", "forward_ms", "exported_ms",
                                          "exported_speedup", "device") if k in b}})
    return pd.DataFrame(rows).set_index(["dataset", "backbone"])
