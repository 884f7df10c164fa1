"""Real pictures as a training set (issue 20): the real-picture models and the data-efficiency curve.

Stage 06 (``notebooks/06_sim_to_real.ipynb``) runs these after scoring the render models on the real
pictures (:func:`lab.detection.offline.sim_to_real`):

- :func:`train_real_models` -- every ``sim2real.models`` entry (e.g. ``R50-FPN_sdi``: R50-FPN on the real
  ``sdi`` train split, fine-tuned from the Dataset-2 renders, ``init: dataset2``) through the detection
  stage's own :func:`~lab.detection.runner.train_and_evaluate`, metrics in
  ``<detection.metrics_dir>/03_detectron2_<name>.json``;
- :func:`data_efficiency` -- real test box mAP@0.5, segm / key-point AP50 (pluckable), P2 precision / recall
  and the median picking-point error against N real training pictures (N = 0: renders only; the
  ``sim2real.curve.sizes``; all), from scratch and from the renders, over seeded nested subsets
  (:func:`nested_subsets`: 10 in 30 in 100);
- :func:`real_photo_statistics` -- the domain-gap statistics of the real pictures measured from the
  root (the recorded :data:`lab.synth.dataset2.REAL_STRAWDI_PHOTOS` only as a fallback, named so).

Without real training pictures every part is skipped and says so (``skipped``, ``reason``,
``how_to_enable``).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import get_path, read_json, write_json
from ..params import MISSING
from .config import DetectionConfig, ModelSpec
from .offline import SimToRealConfig
from .runner import HOW_TO_ENABLE_REAL, train_and_evaluate, train_pictures

__all__ = ["CurveConfig", "SimToRealStageConfig", "CURVE_METRICS", "STARTS", "nested_subsets", "curve_points",
           "curve_iterations", "curve_cache_key", "real_part_time", "real_part_text", "real_models_summary", "real_config", "curve_entry", "train_real_models", "data_efficiency",
           "curve_table", "plot_curve", "published_anchors", "transfer_table", "sdi_table3", "real_photo_statistics", "domain_gap", "REALISM_NOTES", "realism_text", "check_stage"]

#: the curve's scores: name -> path in :func:`~lab.detection.runner.evaluation_metrics`
CURVE_METRICS: dict[str, str] = {
    "box_map50": "box_map50",
    "segm.pluckable.AP50": "table3.segm.pluckable.AP50",
    "keypoints.pluckable.AP50": "table3.keypoints.pluckable.AP50",
    # P2's pluckable precision / recall at the threshold chosen on val (the model's operating point) ...
    "p2.precision": "p2_operating.precision",
    "p2.recall": "p2_operating.recall",
    "p2.threshold": "p2_operating.threshold",
    # ... and at P1 / P2's fixed 0.5
    "p2.precision@0.5": "p2.all.pluckable_precision",
    "p2.recall@0.5": "p2.all.pluckable_recall",
    "picking.median_px": "picking.pluckable.pick_err_px_median",
}
#: the starts of a real training: none (the render model as it is), random weights, the render model
STARTS = ("renders_only", "scratch", "from_renders")


@dataclass
class CurveConfig:
    """``sim2real.curve``: the data-efficiency curve."""

    backbones: list[str] = MISSING        # one curve each (its render model: <backbone>_<renders_dataset>)
    sizes: list[int] = MISSING            # N real training pictures, increasing (nested subsets), then all
    seed: int = MISSING                   # the subsets' permutation
    eval_split: str = MISSING             # the real split every point is scored on
    eval_max_images: int = MISSING        # 0 = the whole split

    def __post_init__(self):
        if list(self.sizes) != sorted(set(self.sizes)) or not all(n > 0 for n in self.sizes):
            raise ValueError(f"sizes must be increasing positive numbers, got {self.sizes}")


@dataclass
class SimToRealStageConfig(SimToRealConfig):
    """params.yaml's ``sim2real`` section with the real-picture trainings of issue 20."""

    models: dict[str, ModelSpec] = MISSING   # {<backbone>_<dataset>: backbone, real data set, init}
    curve: CurveConfig = MISSING
    renders_metrics: str = MISSING           # stage 00's Dataset-2 metrics: the renders' photo statistics


def nested_subsets(image_ids, sizes, *, seed: int) -> dict[int, list[int]]:
    """Seeded nested subsets of ``image_ids``: one permutation (``numpy.random.default_rng(seed)``)
    of the sorted ids, each subset its first N (so N = 10 lies in N = 30), sorted. Sizes above the
    number of ids are left out.

    >>> s = nested_subsets(range(100), [10, 30], seed=1)
    >>> set(s[10]) < set(s[30]), len(s[30]), nested_subsets(range(5), [3, 9], seed=1).keys()
    (True, 30, dict_keys([3]))
    """
    ids = sorted(int(i) for i in image_ids)
    order = np.random.default_rng(int(seed)).permutation(len(ids))
    return {int(n): sorted(ids[i] for i in order[: int(n)]) for n in sizes if int(n) <= len(ids)}


def curve_points(n_train: int, sizes) -> list[str]:
    """The curve's N labels for a train split of ``n_train`` pictures: each size below it, then ``all``.

    >>> curve_points(100, [10, 30, 100]), curve_points(0, [10])
    (['10', '30', 'all'], [])
    """
    if n_train <= 0:
        return []
    return [str(n) for n in sizes if n < n_train] + ["all"]


def curve_iterations(dcfg: DetectionConfig, *, backbone: str, dataset: str, sizes: dict[str, int]) -> dict[str, int]:
    """``{N: iterations}`` of the curve's trainings: the detection profile's schedule for ``dataset``
    (:func:`lab.detection.config.schedule`: epochs over N pictures with its floor) per ``sizes`` ({N: pictures}).
    Early stopping may end a point sooner (its metrics say where: ``schedule.iterations_trained``)."""
    from .config import build_config, schedule

    prof = dcfg.profiles[dcfg.profile]
    batch = int(build_config(backbone, dcfg, dataset=dataset).SOLVER.IMS_PER_BATCH)
    return {str(n): schedule(prof, backbone=backbone, dataset=dataset, n_train=int(k), ims_per_batch=batch)["max_iter"]
            for n, k in sizes.items()}


def real_config(dcfg: DetectionConfig, spec: ModelSpec) -> DetectionConfig:
    """The ``detection`` section for one real model: its backbone, data set and start."""
    return dataclasses.replace(dcfg, backbone=spec.backbone, dataset=spec.dataset, init=spec.init)


def curve_entry(scores: dict) -> dict:
    """The curve's six numbers of one evaluation (:data:`CURVE_METRICS`; None where undefined).

    >>> curve_entry({"box_map50": 50.0, "p2_operating": {"precision": 0.5}})["p2.precision"]
    0.5
    """
    out = {}
    for name, path in CURVE_METRICS.items():
        v = get_path(scores, path)
        out[name] = None if v is None or (isinstance(v, float) and np.isnan(v)) else float(v)
    return out


def _skipped(reason: str) -> dict:
    return {"skipped": True, "reason": reason, "how_to_enable": HOW_TO_ENABLE_REAL}


def train_real_models(cfg: SimToRealStageConfig, dcfg: DetectionConfig, *, eval_json: str | os.PathLike | None = None) -> dict:
    """Train and evaluate every ``cfg.models`` entry (:func:`~lab.detection.runner.train_and_evaluate`:
    a train split without pictures writes the skipped metrics), scored on ``eval_json`` (stage 06: the real
    pictures the renders never saw, :func:`lab.detection.offline.unseen_split`; None: the eval split);
    each model's metrics file is written as soon as it is evaluated. {name: metrics}."""
    return {name: train_and_evaluate(real_config(dcfg, spec), eval_json=eval_json) for name, spec in cfg.models.items()}


def _subset_file(coco: dict, ids: list[int], out: Path, *, source: Path) -> Path:
    from ..datasets import coco_image_root

    keep = set(ids)
    info = dict(coco.get("info", {}), image_root=os.path.relpath(coco_image_root(source, coco), out.parent))
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, dict(coco, info=info, images=[im for im in coco["images"] if im["id"] in keep],
                         annotations=[a for a in coco["annotations"] if a["image_id"] in keep]), indent=None)
    return out


def curve_cache_key(dc: DetectionConfig, *, iterations: int, train_ids: list[int], eval_ids: list[int],
                    eval_file: str | os.PathLike, overrides: dict) -> str:
    """SHA-256 of what one curve point's metrics come from: its ``detection`` config (``dc``), iterations,
    the training and evaluation picture ids, the evaluation file, the trainer overrides and, when it
    starts from a render model (``dc.init`` not scratch), that weights file's size and mtime. A rerun
    reuses a point whose cached metrics carry the same key (:func:`data_efficiency`)."""
    import hashlib
    import json

    init = None
    if dc.init != "scratch":
        w = Path(dc.models_dir) / f"{dc.backbone}_{dc.init}" / "model_final.pth"
        init = [str(w), w.stat().st_size, w.stat().st_mtime_ns] if w.is_file() else [str(w), None, None]
    payload = {"config": dataclasses.asdict(dc), "iterations": int(iterations), "train_ids": sorted(train_ids),
               "eval_ids": sorted(eval_ids), "eval_file": str(eval_file), "overrides": overrides, "init_weights": init}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode()).hexdigest()


def data_efficiency(cfg: SimToRealStageConfig, dcfg: DetectionConfig, *, trained: dict | None = None,
                    render_annotations: str | os.PathLike | None = None) -> dict:
    """The data-efficiency curve: per ``cfg.curve.backbones`` and start (:data:`STARTS`) and per N,
    :func:`curve_entry` on the real evaluation split: ``curve.eval_split`` with the pictures the renders
    are laid out from dropped (:func:`lab.detection.offline.unseen_split` with ``render_annotations``;
    when none is left, the next of ``sim2real.splits``; ``eval_split``, ``n_dropped_overlap`` and
    ``dropped`` say which). ``renders_only`` is N = 0 (the render model);
    ``scratch`` / ``from_renders`` train on the nested subsets (:func:`nested_subsets`) with the detection
    profile's schedule for N pictures (:func:`curve_iterations`: epochs with a floor, early stopping on val, the
    best val checkpoint; ``all``: the whole split; the ``from_renders`` point reuses a ``trained`` model of
    :func:`train_real_models` with that backbone and start when it was scored on the same split). Models under
    ``<results_dir>/curve/<backbone>_<start>_<N>``, each point's metrics in ``<results_dir>/curve/<name>.json``
    as soon as it is evaluated, with its :func:`curve_cache_key`: a rerun reuses a point whose key is unchanged
    instead of training it again (``cached`` lists them). Skipped (the reason, how to enable) without pictures."""
    from .offline import evaluate_model, unseen_split

    real, curve = cfg.real_dataset, cfg.curve
    coco_dir = Path(cfg.coco_root) / real
    train_file = coco_dir / f"{dcfg.train_split}.json"
    n_train = train_pictures(train_file)
    out = {"seed": int(curve.seed), "eval_split": curve.eval_split}
    meta_file = coco_dir / "meta.json"
    order = [curve.eval_split, *[s for s in cfg.splits if s != curve.eval_split]]
    if meta_file.is_file():
        unseen = unseen_split(cfg, render_annotations=render_annotations, splits=order, meta=read_json(meta_file))
    else:  # a hand-made COCO root: the eval split as it is
        js = coco_dir / f"{curve.eval_split}.json"
        unseen = ({"split": curve.eval_split, "coco": str(js), "n_dropped_overlap": 0, "dropped": [], "tried": {},
                   "overlap_checked": False} if train_pictures(js) else None)
    if n_train == 0 or unseen is None:
        return {**out, **_skipped(f"no real pictures in {train_file}" if n_train == 0 else
                                  f"no real pictures the renders never saw in {', '.join(order)} of {coco_dir}")}
    eval_split, eval_file = unseen["split"], Path(unseen["coco"])
    out.update(eval_split=eval_split, n_dropped_overlap=unseen["n_dropped_overlap"], dropped=unseen["dropped"],
               eval_coco=str(eval_file))
    coco = read_json(train_file)
    ids = [im["id"] for im in coco["images"] if im.get("image_available", True)]
    eval_ids = sorted(im["id"] for im in read_json(eval_file)["images"])
    if curve.eval_max_images:
        eval_ids = eval_ids[: int(curve.eval_max_images)]
    subsets = nested_subsets(ids, curve.sizes, seed=curve.seed)
    points = curve_points(len(ids), curve.sizes)
    sizes = {n: (len(ids) if n == "all" else int(n)) for n in points}
    work = Path(cfg.results_dir) / "curve"
    work.mkdir(parents=True, exist_ok=True)
    if curve.eval_max_images:
        from ..datasets import write_coco_subset

        eval_file = write_coco_subset(eval_file, eval_ids, work / f"eval_{eval_split}_first{int(curve.eval_max_images)}.json")
    out.update(skipped=False, n_train_images=len(ids), subsets={str(n): s for n, s in subsets.items()},
               models={}, cached=[], iterations={}, points={})
    for backbone in curve.backbones:
        iters = curve_iterations(dcfg, backbone=backbone, dataset=real, sizes=sizes)
        out["iterations"][backbone] = iters
        render_dir = Path(dcfg.models_dir) / f"{backbone}_{cfg.renders_dataset}"
        m, res = evaluate_model(render_dir, eval_file, cfg=dcfg, max_images=0, progress=False)
        per = {"renders_only": {"0": curve_entry({**m["scores"], "p2_operating": _at_model_threshold(
            render_dir, eval_file, res, match_iou=dcfg.match_iou)})}, "scratch": {}, "from_renders": {}}
        for start in ("scratch", "from_renders"):
            init = "scratch" if start == "scratch" else cfg.renders_dataset
            spec = ModelSpec(backbone=backbone, dataset=real, init=init)
            reuse = [n for n, s in cfg.models.items() if (s.backbone, s.dataset, s.init) == (backbone, real, init)]
            for n in points:
                t = trained.get(reuse[0]) if (trained and reuse) else None
                if (n == "all" and t and not t.get("skipped") and t.get("eval_coco") == str(eval_file)):
                    per[start][n] = curve_entry(t)
                    out["points"][f"{backbone}_{start}_{n}"] = _point_time(t)
                    continue
                name = f"{backbone}_{start}_{n}"
                dc = real_config(dcfg, spec)
                sub = train_file if n == "all" else _subset_file(coco, subsets[int(n)], work / f"train_{n}.json",
                                                                 source=train_file)
                key = curve_cache_key(dc, iterations=iters[n], train_ids=ids if n == "all" else subsets[int(n)],
                                      eval_ids=eval_ids, eval_file=eval_file, overrides={})
                cached_file = work / f"{name}.json"
                cached = read_json(cached_file) if cached_file.is_file() else {}
                if cached.get("curve_cache_key") == key and not cached.get("skipped"):
                    per[start][n] = curve_entry(cached)
                    out["points"][name] = _point_time(cached)
                    out["cached"].append(name)
                    continue
                mm = train_and_evaluate(dc, train_json=sub, eval_json=eval_file, out_dir=work / name,
                                        metrics_file=cached_file, benchmark=False, timing=False)
                write_json(cached_file, {**mm, "curve_cache_key": key})
                per[start][n] = curve_entry(mm)
                out["points"][name] = _point_time(mm)
        out["models"][backbone] = per
    return out


def _at_model_threshold(model_dir: Path, eval_file: Path, results: list, *, match_iou: float) -> dict:
    """P2's pluckable precision / recall on ``eval_file`` at the model's own val-chosen threshold
    (``operating_point.json``, written when it was trained); empty without one."""
    from .evaluate import detector_metrics, load_coco

    op_file = model_dir / "operating_point.json"
    t = read_json(op_file).get("threshold") if op_file.is_file() else None
    if t is None:
        return {}
    a = detector_metrics(load_coco(eval_file), results, score_thresh=float(t), match_iou=match_iou)["all"]
    return {"threshold": float(t), "precision": a["pluckable_precision"], "recall": a["pluckable_recall"]}


def _point_time(m: dict) -> dict:
    """What one trained point cost: iterations trained, the kept one, wall seconds, seconds per step."""
    sch, b = m.get("schedule") or {}, m.get("benchmark") or {}
    return {"iterations": m.get("max_iter"), "best_iteration": sch.get("best_iteration"),
            "stopped_early": sch.get("stopped_early") is not None, "train_wall_s": b.get("train_wall_s"),
            "s_per_iter": b.get("train_s_per_iter")}


def real_models_summary(real_models: dict, *, split: str | None, n_dropped_overlap: int | None) -> dict:
    """Stage 06's ``real_models`` entry: per real-picture model its start, training pictures, iterations and
    schedule, the split it was scored on and the pictures dropped from it (render layouts), and the curve's
    scores (:func:`curve_entry`); a skipped model its reason."""
    return {k: {"skipped": True, "reason": m["reason"]} if m.get("skipped") else
            {"backbone": m["backbone"], "init": m["init"], "n_train_images": m["n_train_images"],
             "iterations": m["max_iter"], "schedule": m.get("schedule"), "split": split,
             "n_dropped_overlap": n_dropped_overlap, **curve_entry(m)}
            for k, m in real_models.items()}


def real_part_text(t: dict) -> str:
    """One line of :func:`real_part_time`: measured minutes, and hours estimated per backbone.

    >>> real_part_text({"measured_s": 600.0, "n_pictures_estimated": 2800, "epochs": 8.0, "estimated_s": {"R50-FPN": 7200.0}})
    'real part (measured here): 10.0 min of training; estimated for 2,800 real pictures at 8 epochs: R50-FPN 2.0 h'
    """
    return (f"real part (measured here): {t['measured_s'] / 60:.1f} min of training; estimated for "
            f"{t['n_pictures_estimated']:,} real pictures at {t['epochs']:g} epochs: "
            + ", ".join(f"{b} {v / 3600:.1f} h" for b, v in t["estimated_s"].items()))


def real_part_time(curve: dict, real_models: dict, *, n_pictures: int, epochs: float, ims_per_batch: int) -> dict:
    """The real part's time: measured (the curve's trained points and the real models, wall seconds) and, per
    backbone, estimated for a root of ``n_pictures`` training pictures: ``epochs`` passes at the measured
    seconds per step of that backbone's real model (``ims_per_batch`` pictures a step), evaluations left out.

    >>> t = real_part_time({"points": {"a": {"train_wall_s": 60.0}}},
    ...                    {"R50-FPN_sdi": {"backbone": "R50-FPN", "benchmark": {"train_wall_s": 120.0, "train_s_per_iter": 1.0}}},
    ...                    n_pictures=2800, epochs=8, ims_per_batch=2)
    >>> t["measured_s"], t["estimated_s"]["R50-FPN"]
    (180.0, 11200.0)
    """
    measured = sum(float(p.get("train_wall_s") or 0.0) for name, p in (curve.get("points") or {}).items()
                   if name not in {f"{m.get('backbone')}_from_renders_all" for m in real_models.values()})
    measured += sum(float((m.get("benchmark") or {}).get("train_wall_s") or 0.0) for m in real_models.values()
                    if not m.get("skipped"))
    est = {m["backbone"]: float(epochs) * int(n_pictures) / int(ims_per_batch) * float(m["benchmark"]["train_s_per_iter"])
           for m in real_models.values() if not m.get("skipped")}
    return {"measured_s": measured, "n_pictures_estimated": int(n_pictures), "epochs": float(epochs),
            "estimated_s": est}


def curve_table(curve: dict):
    """pandas DataFrame of :func:`data_efficiency`: rows (backbone, start, N), the six scores."""
    import pandas as pd

    rows = [{"backbone": b, "start": start, "N": n, **v}
            for b, per in curve.get("models", {}).items() for start, pts in per.items() for n, v in pts.items()]
    return pd.DataFrame(rows, columns=["backbone", "start", "N", *CURVE_METRICS]).set_index(["backbone", "start", "N"])


def plot_curve(axes, curve: dict, *, published: dict | None = None) -> None:
    """Draw the curve (x: N real training pictures, ``all`` at the split's size) on three axes: box
    mAP@0.5, segm AP50 and key-point AP50 (pluckable); the anchors as horizontal lines: renders only
    (N = 0) and ``published`` ({metric: P1's figure on real StrawDI pictures, Table III Dataset-2})."""
    n_all = curve.get("n_train_images", 0)
    for ax, key in zip(axes, ("box_map50", "segm.pluckable.AP50", "keypoints.pluckable.AP50")):
        for b, per in curve.get("models", {}).items():
            r0 = per["renders_only"]["0"].get(key)
            if r0 is not None:
                ax.axhline(r0, ls=":", color="grey", label=f"{b} renders only (N = 0)")
            for start in ("scratch", "from_renders"):
                pts = [(n_all if n == "all" else int(n), v.get(key)) for n, v in per[start].items()]
                pts = [(x, y) for x, y in pts if y is not None]
                if pts:
                    ax.plot(*zip(*sorted(pts)), marker="o", label=f"{b} {start.replace('_', ' ')}")
        if published and published.get(key) is not None:
            ax.axhline(published[key], ls="--", color="k", label=f"P1 published ({published[key]:.1f})")
        ax.set(xscale="log", xlabel="real training pictures N", title=f"real {key}", ylim=(0, 100))
    axes[0].set_ylabel("AP50 (%)")
    axes[-1].legend(fontsize=7)


def published_anchors() -> dict:
    """P1's figures on real StrawDI pictures (Table III, Dataset-2, pluckable AP50; the best of its
    backbones there) keyed as the curve's scores; P1 publishes no box mAP.

    >>> published_anchors()
    {'segm.pluckable.AP50': 72.12, 'keypoints.pluckable.AP50': 64.32}
    """
    from ..papers import table3_rows

    rows = [r for r in table3_rows("dataset2") if r["class"] == "pluckable"]
    return {f"{'keypoints' if t == 'kp' else t}.pluckable.AP50": max(r["AP50"] for r in rows if r["task"] == t)
            for t in ("segm", "kp")}


def transfer_table(curve: dict):
    """Realism judged by transfer: per curve backbone, renders only (N = 0), fine-tuned from the renders
    and real only (from scratch) on all the real training pictures, the six scores on the real test split."""
    import pandas as pd

    rows = []
    for b, per in curve.get("models", {}).items():
        for label, start, n in (("renders only", "renders_only", "0"), ("fine-tuned from renders", "from_renders", "all"),
                                ("real only (scratch)", "scratch", "all")):
            if n in per.get(start, {}):
                rows.append({"backbone": b, "model": label, **per[start][n]})
    return pd.DataFrame(rows, columns=["backbone", "model", *CURVE_METRICS]).set_index(["backbone", "model"])


def sdi_table3(models: list[dict]):
    """Table III of the real-picture models (data set ``sdi``) beside P1's published Dataset-2 column
    (P1's Dataset-2 is the real StrawDI_Db1): :func:`~lab.detection.summary.paper_table3` with ``sdi``
    read as P1's ``dataset2``; the P1 rows are every backbone P1 published there."""
    import pandas as pd

    from ..papers import table3_rows
    from .summary import summary_table

    lab = summary_table([m for m in models if not m.get("skipped")])
    p1 = pd.DataFrame([{"who": f"P1 {r['backbone']}", **r} for r in table3_rows("dataset2")])
    p1["task"] = p1["task"].replace({"kp": "keypoints"})
    rows = [p1[["who", "task", "class", "AP50", "AP70", "AP90"]]]
    if len(lab):
        lab = lab.assign(who="lab " + lab["backbone"] + " (sdi)")
        rows.insert(0, lab[["who", "task", "class", "AP50", "AP70", "AP90"]])
    return pd.concat(rows).pivot_table(index=["task", "class"], columns="who", values="AP50")


def real_photo_statistics(cfg: SimToRealConfig, *, split: str, max_pictures: int = 30,
                          coco_json: str | os.PathLike | None = None) -> dict:
    """The domain-gap statistics of the real pictures (:func:`lab.synth.dataset2.picture_statistics`
    pooled), measured on the first ``max_pictures`` of the real ``split`` (``coco_json``: that split's
    file instead, e.g. :func:`lab.detection.offline.unseen_split`'s) whenever the root holds them; else
    the recorded :data:`lab.synth.dataset2.REAL_STRAWDI_PHOTOS`, with their provenance (``source``).

    The converted files number categories from 1 (:func:`lab.schema.coco_categories`): the id
    convention is read from the file's own categories; berries of no class
    (:data:`lab.schema.UNKNOWN_CLASS`: label PNGs without JSONs) stay out of the per-class berry colours.
    """
    from ..datasets import coco_image_root, resolve_image
    from ..schema import CLASSES
    from ..synth.dataset2 import REAL_STRAWDI_PHOTOS, picture_statistics, pool_statistics
    from .inference import read_rgb

    js = Path(coco_json) if coco_json else Path(cfg.coco_root) / cfg.real_dataset / f"{split}.json"
    if train_pictures(js) == 0:
        return {**REAL_STRAWDI_PHOTOS, "measured": False,
                "source": f"recorded figures ({REAL_STRAWDI_PHOTOS['source']}): no real pictures in {js}"}
    coco = read_json(js)
    root = coco_image_root(js, coco)
    cats = sorted(coco["categories"], key=lambda c: c["id"])
    if [c["name"] for c in cats[: len(CLASSES)]] != list(CLASSES):
        raise ValueError(f"{js}: categories {[c['name'] for c in cats]} do not start with the lab's {list(CLASSES)}")
    first_id = int(cats[0]["id"])
    class_ids = {int(c["id"]) for c in cats[: len(CLASSES)]}
    by_image: dict = {}
    for a in coco["annotations"]:
        if int(a["category_id"]) in class_ids:
            by_image.setdefault(a["image_id"], []).append(a)
    ims = [im for im in sorted(coco["images"], key=lambda im: im["id"]) if im.get("image_available", True)]
    stats = [picture_statistics(read_rgb(resolve_image(im, image_root=root)), by_image.get(im["id"], []),
                                first_id=first_id)
             for im in ims[:max_pictures]]
    return {**pool_statistics(stats), "measured": True, "n_pictures": len(stats),
            "source": f"measured now on {len(stats)} real {split} pictures of {js}"}


def domain_gap(renders_metrics: str | os.PathLike, real: dict):
    """The domain-gap table (:func:`lab.synth.dataset2.domain_gap_table`) of the renders' pooled photo
    statistics per light (``domain_gap`` of stage 00's Dataset-2 metrics file) against ``real``
    (:func:`real_photo_statistics`: measured from the root when it holds pictures)."""
    from ..synth.dataset2 import domain_gap_table

    gap = read_json(renders_metrics)["domain_gap"]
    return domain_gap_table({k: v for k, v in gap.items() if k != "reference"}, reference=real)


#: what the Dataset-2 renderer does about the photos' structure (issue 20, item 6)
REALISM_NOTES = {
    "canopy at the top": "the renderer draws the plant's own leaves (synth2 n_leaves: 3-7 per picture, grown "
                         "from the berries' crowns, shaded, with a cuticle sheen) behind the berries and the "
                         "annotation's occluders over them; it draws no canopy band across the top of the frame",
    "berries on long peduncles": "each berry gets a thin green peduncle from its calyx through the real "
                                 "picking point, 0.6-1.6 times the calyx-to-picking-point distance beyond it "
                                 "(synth2 peduncle_width_px 2-6): shorter than the photos' long hanging stems",
    "dark mulch with a sheen": "the ground is grey plastic mulch (synth2 mulch_grey 95-135) with folds, sunlit "
                               "reflections, dust, streaks and drops under the three lights: a lighter grey than "
                               "the photos' dark mulch",
}


def realism_text(curve: dict) -> str:
    """What the curve says the structural differences are worth: the box mAP@0.5 the real pictures add
    over the renders (first curve model; N = 10 and all, from renders), or why it cannot say yet."""
    lines = [f"- **{k}**: {v}." for k, v in REALISM_NOTES.items()]
    if curve.get("skipped"):
        lines.append(f"\nWhat the curve says they are worth: not measured here ({curve['reason']}); with real "
                     "pictures, the gain of fine-tuning over renders only at N = 10 bounds what closing these "
                     f"differences in the renderer could buy. To turn it on: {curve['how_to_enable']}.")
        return "\n".join(lines)
    b, per = next(iter(curve["models"].items()))
    r0 = per["renders_only"]["0"]["box_map50"]
    gains = {n: (v["box_map50"] - r0 if v["box_map50"] is not None and r0 is not None else None)
             for n, v in per["from_renders"].items()}
    lines.append(f"\nWhat the curve says ({b}, box mAP@0.5 on real {curve['eval_split']} pictures): renders only "
                 f"{r0}; fine-tuned from the renders, gain over renders only per N: "
                 + ", ".join(f"N = {n}: {g:+.1f}" if g is not None else f"N = {n}: n/a" for n, g in gains.items())
                 + ". The gain at the smallest N is what a few real pictures (their canopy, peduncles and mulch included) "
                 "add to the renders: the most that closing these differences in the renderer could be worth at that N.")
    return "\n".join(lines)


def check_stage(metrics: dict, real_models: dict, cfg: SimToRealStageConfig, *, examples: list) -> None:
    """Stage 06's final checks (AssertionError naming what is wrong): every render model scored, or the stage
    skipped saying how to turn it on; the split used and the pictures dropped agree; each operating point was
    chosen (or says why not); every real-picture model was scored on the same unseen pictures with its val
    threshold recorded; the curve has every start and the same N from scratch and from the renders."""
    curve = metrics["curve"]
    assert metrics["skipped"] or set(metrics["models"]) == set(cfg.backbones), "a render model was not scored"
    if metrics["skipped"]:
        assert "convert.sdi_root" in metrics["how_to_enable"] and not examples, "skipped without saying how to enable"
    else:
        assert metrics["split"] in cfg.splits and examples, f"split {metrics['split']} / no examples"
        assert metrics["n_dropped_overlap"] == len(metrics["dropped"]) and metrics["overlap_checked"], "overlap not checked"
        for backbone, m in metrics["models"].items():
            assert m["n_real_images"] > 0 and m["real"]["box AP"] is not None, backbone
            op = m["operating"]
            assert op["at_0.5"]["threshold"] == 0.5 and ((op["val_threshold"]["threshold"] is None)
                                                         == (op["at_val_threshold"] is None)), backbone
    assert curve["skipped"] or (curve["eval_split"] in [cfg.curve.eval_split, *cfg.splits]
                                and curve["n_dropped_overlap"] == len(curve["dropped"])), "curve split"
    assert set(metrics["real_models"]) == set(cfg.models) and curve["skipped"] == (not curve.get("models")), "models"
    for name, m in real_models.items():  # scored on the pictures the renders never saw, the threshold from val
        assert m.get("skipped") or (m["eval_coco"] == metrics["eval_coco"] and "threshold" in m["operating_point"]), name
    for b, per in curve.get("models", {}).items():
        assert set(per) == set(STARTS) and set(per["from_renders"]) == set(per["scratch"]), b

