"""Per-berry training data from a Dataset-1 folder: masks (truth or predicted), features,
clouds and CNN crops, extracted in parallel over images.

Samples are read with :func:`lab.datasets.read_dataset1_sample` (the one reader of the
layout); predicted instances come from the detection stage's COCO results.
"""

from __future__ import annotations

import dataclasses
import os
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

import numpy as np

from ..datasets import Dataset1Sample, dataset1_stems, read_dataset1_sample, sample_stem
from ..io import read_json
from ..masks import greedy_match, mask_iou, segmentation_to_mask
from .config import WeightConfig
from .features import SkipBerry, berry_core, berry_revolution, cnn_input
from .revolution import perturb_mask

__all__ = ["WeightData", "load_predictions", "berry_masks", "berry_instances", "sweep_columns", "extract_dataset", "extract_one"]


@dataclass
class WeightData:
    """Per-berry table plus arrays for the deep baselines.

    table : DataFrame, one row per berry (stem, berry_id, weight_g, truth, features);
    clouds : (N, P, 3) float32, m, camera frame; crops : (N, 4, s, s) float32 or None;
    skipped : reason -> count; seconds : extraction wall time.
    """

    table: Any
    clouds: np.ndarray
    crops: Optional[np.ndarray]
    skipped: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


def load_predictions(path: str | os.PathLike, *, coco_images: str | os.PathLike | None = None) -> dict[str, list[dict]]:
    """Predicted instances per image -> {stem: [instance dict with 'segmentation']}.

    Accepted layouts: ``{"<file_name or stem>": [inst, ...]}``, the same under an
    ``"images"`` key, or a list of ``{"file_name": ..., "instances": [...]}``. Each instance
    has ``segmentation`` (polygons or COCO RLE) and optionally ``score``. COCO results (a
    list of instances with ``image_id``, as Detectron-2's ``coco_instances_results.json``)
    are keyed by image through ``coco_images``, the COCO file whose image ids they use (the
    conversion stage renumbers images); without it, by ``image_id:<id>`` (the Dataset-1 ids).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: predicted-instance file not found; run the detection stage first or set weight.masks: gt"
        )
    obj = read_json(path)
    if isinstance(obj, dict) and "images" in obj:
        obj = obj["images"]
    if isinstance(obj, list) and obj and all("segmentation" in e and "image_id" in e for e in obj):
        names = {}
        if coco_images:
            names = {im["id"]: im["file_name"] for im in read_json(coco_images).get("images", [])}
        grouped: dict[str, list] = {}
        for e in obj:
            if names and e["image_id"] not in names:
                raise ValueError(f"{path}: image_id {e['image_id']} is not an image of {coco_images}")
            grouped.setdefault(names.get(e["image_id"], f"image_id:{e['image_id']}"), []).append(e)
        obj = grouped
    elif isinstance(obj, list):
        obj = {str(e.get("file_name", e.get("image", e.get("image_id")))): e.get("instances", []) for e in obj}
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: expected a dict of image -> instances")
    out = {}
    for k, v in obj.items():
        stem = sample_stem(k)
        if not isinstance(v, list):
            raise ValueError(f"{path}: instances of '{k}' must be a list")
        out[stem] = v
    return out


def berry_masks(sample: Dataset1Sample, *, instances: Optional[list[dict]], match_iou: float,
                score_min: float) -> tuple[list[tuple[int, np.ndarray]], dict[str, int]]:
    """[(berry_id, (H, W) bool mask)] of one sample, and counts (see :func:`berry_instances`)."""
    found, counts = berry_instances(sample, instances=instances, match_iou=match_iou, score_min=score_min)
    return [(b, m) for b, m, _ in found], counts


def berry_instances(sample: Dataset1Sample, *, instances: Optional[list[dict]], match_iou: float,
                    score_min: float) -> tuple[list[tuple[int, np.ndarray, Optional[np.ndarray]]], dict[str, int]]:
    """[(berry_id, (H, W) bool mask, (5, 3) key-points x y v or None)] of one sample, and counts.

    instances None: the annotated (truth) masks of the berries with a ``berry_id``. Else the
    predicted ``instances`` scoring at least ``score_min``, best score first, each matched
    greedily (:func:`lab.masks.greedy_match`) to the unmatched true berry of highest mask IoU
    if that IoU is at least ``match_iou``; counts ``pred_unmatched`` and ``gt_missed``.
    """
    H, W = sample.height, sample.width
    gt = [(int(a["berry_id"]), segmentation_to_mask(a.get("segmentation", []), H, W), _keypoints(a))
          for a in sample.annotations if a.get("berry_id") is not None]
    if instances is None:
        return gt, {}
    kept = sorted((p for p in instances if float(p.get("score", 1.0)) >= score_min),
                  key=lambda p: -float(p.get("score", 1.0)))
    pm = [segmentation_to_mask(p.get("segmentation", []), H, W) for p in kept]
    pairs = greedy_match(mask_iou(pm, [g for _, g, _ in gt], H, W), min_iou=match_iou) if pm and gt else []
    out = [(gt[j][0], pm[i], _keypoints(kept[i])) for i, j in pairs]
    return out, {"pred_unmatched": len(pm) - len(out), "gt_missed": len(gt) - len(out)}


def _keypoints(inst: dict) -> Optional[np.ndarray]:
    """(5, 3) key-points of an annotation / prediction, or None (absent or all zero)."""
    kp = inst.get("keypoints")
    if kp is None or len(kp) != 15:
        return None
    kp = np.asarray(kp, float).reshape(5, 3)
    return kp if np.any(kp[:, :2] != 0) else None


def sweep_columns(cfg: WeightConfig) -> list[str]:
    """The noise-sweep volume columns: ``rev_kp<px>_volume_cm3`` and ``rev_mask<px>_volume_cm3``.

    >>> from types import SimpleNamespace
    >>> from lab.params import load_config
    >>> from lab.weight.config import SweepConfig
    >>> sweep = load_config(SweepConfig, {"keypoint_px": [0, 2], "axis_refit": 3, "mask_px": [-1, 1]}, section="weight.sweep")
    >>> sweep_columns(SimpleNamespace(sweep=sweep))
    ['rev_kp0_volume_cm3', 'rev_kp2_volume_cm3', 'rev_mask-1_volume_cm3', 'rev_mask+1_volume_cm3']
    """
    return ([f"rev_kp{p:g}_volume_cm3" for p in cfg.sweep.keypoint_px]
            + [f"rev_mask{p:+d}_volume_cm3" for p in cfg.sweep.mask_px])


def _sweep_volumes(cfg: WeightConfig, depth, mask, camera, kp, rng) -> dict[str, float]:
    """The solid of revolution under each sweep setting (key-point noise, mask erosion/dilation),
    and about the mask's own axis (``revolution_nokp_volume_cm3``)."""
    rev = cfg.revolution
    out = {"revolution_nokp_volume_cm3": berry_revolution(depth, mask, camera, rev, None)["revolution_volume_cm3"]}
    for px in cfg.sweep.keypoint_px:
        k = None
        if kp is not None:
            k = kp.copy()
            k[1:3, :2] += rng.normal(0.0, float(px), (2, 2)) if px > 0 else 0.0
        refit = cfg.sweep.axis_refit if px > 0 else rev.axis_refit
        out[f"rev_kp{px:g}_volume_cm3"] = berry_revolution(depth, mask, camera, rev, k, axis_refit=refit)["revolution_volume_cm3"]
    for px in cfg.sweep.mask_px:
        out[f"rev_mask{px:+d}_volume_cm3"] = berry_revolution(depth, perturb_mask(mask, px), camera, rev, kp)["revolution_volume_cm3"]
    return out


def _truth_row(sample: Dataset1Sample, bid: int) -> dict[str, float]:
    t = sample.truth.get(bid, {})
    keys = {"volume_cm3": "volume_cm3", "density_g_cm3": "density_g_cm3", "true_distance_m": "distance_m",
            "length_mm": "length_mm", "visible_fraction": "visible_fraction"}
    return {col: float(t.get(key, np.nan)) for col, key in keys.items()}  # NaN: the real set has no truth


def extract_one(job) -> tuple[list[dict], list, list, dict[str, int]]:
    cfg, stem, instances, with_crops = job
    f = cfg.features
    sample = read_dataset1_sample(cfg.data_dir, stem, camera=dataclasses.asdict(cfg.camera), rgb=with_crops)
    found, counts = berry_instances(sample, instances=instances, match_iou=cfg.match_iou, score_min=cfg.score_min)
    counts = dict(counts)
    rows, clouds, crops = [], [], []
    rng = np.random.default_rng([int(cfg.seed), zlib.crc32(stem.encode())])
    for bid, mask, kp in found:
        if bid not in sample.weights:
            counts["no_label"] = counts.get("no_label", 0) + 1
            continue
        try:
            feats, pts, _, _ = berry_core(sample.depth, mask, sample.camera, f, rng, rev=cfg.revolution, keypoints=kp)
        except SkipBerry as s:
            counts[s.reason] = counts.get(s.reason, 0) + 1
            continue
        sweep = _sweep_volumes(cfg, sample.depth, mask, sample.camera, kp, rng)
        rows.append({"stem": stem, "berry_id": bid, "weight_g": sample.weights[bid], **_truth_row(sample, bid), **feats,
                     **sweep})
        n = f.pn_points
        clouds.append(pts[rng.choice(len(pts), n, replace=len(pts) < n)].astype(np.float32))
        if with_crops:
            crops.append(cnn_input(sample.rgb, sample.depth, mask, crop_px=f.crop_px, out_px=f.cnn_px))
    return rows, clouds, crops, counts


def _stage_predictions(cfg: WeightConfig, stems: list[str]) -> tuple[list[str], Optional[dict[str, list]]]:
    """The stems to read and, with ``masks: pred``, each one's predicted instances."""
    if cfg.masks == "gt":
        return stems, None
    preds = load_predictions(cfg.predictions, coco_images=cfg.predictions_images)
    if cfg.predictions_images:
        stems = [s for s in stems if s in preds]  # the images the detector was run on
    if any(k.startswith("image_id:") for k in preds):
        ids = {s: read_json(Path(cfg.data_dir) / f"{s}.json").get("image_id") for s in stems}
        return stems, {s: preds.get(s, preds.get(f"image_id:{ids[s]}", [])) for s in stems}
    return stems, {s: preds.get(s, []) for s in stems}


def extract_dataset(cfg: WeightConfig, *, progress: bool) -> WeightData:
    """Features of every berry of ``cfg.data_dir`` (parallel over images, ``cfg.n_jobs``).

    ``cfg.masks`` = ``"gt"`` (annotation polygons) or ``"pred"`` (``cfg.predictions``, matched
    to the truth by mask IoU for the weight label, see :func:`berry_masks`); the first
    ``cfg.limit_images`` images (0: all); CNN crops only when ``"cnn"`` is among ``cfg.methods``.
    """
    import pandas as pd
    from tqdm.auto import tqdm

    stems = dataset1_stems(cfg.data_dir)[: cfg.limit_images or None]
    stems, preds = _stage_predictions(cfg, stems)
    with_crops = "cnn" in cfg.methods
    jobs = [(cfg, s, preds[s] if preds is not None else None, with_crops) for s in stems]
    t0 = time.perf_counter()
    if cfg.n_jobs > 1:
        import multiprocessing as mp

        import open3d  # noqa: F401  (loaded before the fork, so workers do not re-register it with Jupyter)

        with ProcessPoolExecutor(max_workers=cfg.n_jobs, mp_context=mp.get_context("fork")) as ex:
            results = list(tqdm(ex.map(extract_one, jobs, chunksize=4), total=len(jobs), disable=not progress, desc="features"))
    else:
        results = [extract_one(j) for j in tqdm(jobs, disable=not progress, desc="features")]
    secs = time.perf_counter() - t0
    rows, clouds, crops, skipped = [], [], [], {}
    for r, cl, cr, cnt in results:
        rows += r
        clouds += cl
        crops += cr
        for k, v in cnt.items():
            skipped[k] = skipped.get(k, 0) + v
    n = cfg.features.pn_points
    return WeightData(
        table=pd.DataFrame(rows),
        clouds=np.stack(clouds) if clouds else np.zeros((0, n, 3), np.float32),
        crops=np.stack(crops) if crops else None,
        skipped=skipped,
        seconds=secs,
    )
