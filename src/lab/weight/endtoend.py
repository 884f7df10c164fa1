"""End to end: the weight of the berries the detector finds, from what a camera and the lab's
detector give (the detection stage's COCO results on the Dataset-1 test split).

Each predicted instance scoring at least the threshold becomes a feature row from its own
mask and key-points, the depth and the intrinsics only (:func:`camera_only_berries`, through
:func:`~.camera_only.detector_berry`: the mask refined by the depth, the key-point axis when it
agrees with the mask, the occlusion cue from the depth). Only then is it matched to a true
berry by mask IoU (:func:`~.data.berry_instances`), for its weight label. Every method of
``weight.methods`` but the oracle (which reads the truth) predicts those rows, trained on the
berries of the images *outside* the detection test split -- with their **annotated** masks
and key-points (the detector was run on the test split only, so no training image has
predicted inputs; :data:`TRAINED_ON` says so in the metrics). The detection rate (matched / true
berries of the test images) is reported beside the PCW.
"""

from __future__ import annotations

import dataclasses
import zlib
from pathlib import Path
from typing import Optional

import numpy as np

from ..datasets import Dataset1Sample, read_dataset1_sample, sample_stem
from ..io import read_json
from ..masks import greedy_match, mask_iou, segmentation_to_mask
from ..papers import P1_PCW_TOLERANCES
from .ablation import CAMERA_ONLY_EXCLUDED, predict_method
from .camera_only import detector_berry, method_inputs
from .config import WeightConfig
from .data import _keypoints, load_predictions
from .evaluation import mae, pcw
from .features import SkipBerry, berry_revolution, cnn_input
from .revolution import fit_density

__all__ = ["TRAINED_ON", "coco_stems", "camera_only_berries", "end_to_end"]

#: what the end-to-end methods are trained on (the detector ran on the test split only)
TRAINED_ON = "annotated-input features of the images outside the detection test split"


def coco_stems(coco_json: str | Path) -> list[str]:
    """Dataset-1 stems of the images of a COCO file (``images[].file_name``), in file order.

    Raises FileNotFoundError naming the file when it is missing.
    """
    p = Path(coco_json)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: COCO file of the detection test split not found (run the convert stage)")
    return [sample_stem(im["file_name"]) for im in read_json(p).get("images", [])]


def camera_only_berries(sample: Dataset1Sample, instances: list[dict], cfg: WeightConfig, *, score_min: float,
                        with_crops: bool = False) -> list[dict]:
    """Feature rows of one image's predicted instances scoring at least ``score_min`` (best first),
    from ``sample.depth``, ``sample.camera`` (and ``sample.rgb`` for the CNN's crop) only.

    Returns [{"index": position in ``instances``, "coarse": (H, W) bool detector mask, "mask":
    the refined one, "features": dict (with ``revolution_nokp_volume_cm3``), "cloud": (P, 3)
    float32, "crop": (4, s, s) or None}]; an instance without usable depth is left out.
    """
    H, W = sample.depth.shape
    rng = np.random.default_rng([int(cfg.seed), zlib.crc32(sample.stem.encode())])
    order = sorted((i for i, p in enumerate(instances) if float(p.get("score", 1.0)) >= score_min),
                   key=lambda i: -float(instances[i].get("score", 1.0)))
    out = []
    for i in order:
        coarse = segmentation_to_mask(instances[i].get("segmentation", []), H, W)
        try:
            feats, pts, mask = detector_berry(sample.depth, sample.camera, coarse, _keypoints(instances[i]), cfg, rng)
        except SkipBerry:
            continue
        feats["revolution_nokp_volume_cm3"] = berry_revolution(sample.depth, mask, sample.camera, cfg.revolution,
                                                               None)["revolution_volume_cm3"]
        n = cfg.features.pn_points
        cloud = pts[rng.choice(len(pts), n, replace=len(pts) < n)].astype(np.float32)
        crop = (cnn_input(sample.rgb, sample.depth, mask, crop_px=cfg.features.crop_px, out_px=cfg.features.cnn_px)
                if with_crops else None)
        out.append({"index": i, "coarse": coarse, "mask": mask, "features": feats, "cloud": cloud, "crop": crop})
    return out


def _labelled(cfg: WeightConfig, stems: list[str], preds: dict, threshold: float, with_crops: bool):
    """Camera-only rows of the test images, then matched (coarse mask IoU) to the true berries."""
    import pandas as pd

    rows, clouds, crops, n_truth = [], [], [], 0
    for stem in stems:
        smp = read_dataset1_sample(cfg.data_dir, stem, camera=dataclasses.asdict(cfg.camera), rgb=with_crops)
        got = camera_only_berries(smp, preds.get(stem, []), cfg, score_min=threshold, with_crops=with_crops)
        # the truth enters only here, for the label
        gt = [(int(a["berry_id"]), segmentation_to_mask(a.get("segmentation", []), smp.height, smp.width))
              for a in smp.annotations if a.get("berry_id") is not None]
        n_truth += sum(1 for b, _ in gt if b in smp.weights)
        if not got or not gt:
            continue
        pairs = greedy_match(mask_iou([g["coarse"] for g in got], [m for _, m in gt], smp.height, smp.width),
                             min_iou=cfg.match_iou)
        for i, j in pairs:
            bid = gt[j][0]
            if bid not in smp.weights:
                continue
            t = smp.truth.get(bid, {})
            rows.append({"stem": stem, "berry_id": bid, "weight_g": smp.weights[bid],
                         "visible_fraction": float(t.get("visible_fraction", np.nan)), **got[i]["features"]})
            clouds.append(got[i]["cloud"])
            crops.append(got[i]["crop"])
    return pd.DataFrame(rows), clouds, crops, n_truth


def end_to_end(cfg: WeightConfig, table, *, clouds: Optional[np.ndarray] = None,
               crops: Optional[np.ndarray] = None) -> dict:
    """PCW of every camera-capable method of ``cfg.methods`` on the detected berries of the
    detection test split.

    table : the weight stage's per-berry table (annotated masks and key-points), whose rows of
    images outside the test split train each method (density, Random Forests, networks) and
    whose test-split rows are the same berries' annotated-input reference; clouds / crops :
    the table's (for ``pointnet`` / ``cnn``; without them those methods are left out). The
    score threshold is ``cfg.score_min``, or ``cfg.score_min_fallback`` when fewer than
    ``cfg.e2e_min_berries`` berries match at it (``fallback`` says so).
    Returns {threshold, fallback, n_images, n_truth, n_matched, detection_rate (%),
    density_g_cm3, trained_on, methods (list), best (highest PCW@0.2), <method>: {"pcw@t"...,
    mae_g, inputs (list), trained_on}, truth_masks {"pcw@t"..., mae_g, n} (the same berries,
    annotated masks and key-points, solid of revolution), berries (DataFrame: stem, berry_id,
    weight_g, visible_fraction, the camera-only features, pred_<method>, truth_mask_g)}.
    """
    import pandas as pd

    stems = coco_stems(cfg.predictions_images)
    preds = load_predictions(cfg.predictions, coco_images=cfg.predictions_images)
    test = set(stems)
    is_train = ~table["stem"].isin(test).to_numpy()
    train = table[is_train]
    if len(train) == 0:
        raise ValueError(f"{cfg.predictions_images}: every image is in the detection test split; no berry left to train on")
    rho = fit_density(train["weight_g"], train["revolution_volume_cm3"])
    methods = [m for m in cfg.methods if m not in CAMERA_ONLY_EXCLUDED
               and not (m == "pointnet" and clouds is None) and not (m == "cnn" and crops is None)]
    with_crops = "cnn" in methods
    threshold, fallback = cfg.score_min, False
    got, cl, cr, n_truth = _labelled(cfg, stems, preds, threshold, with_crops)
    if len(got) < cfg.e2e_min_berries:
        threshold, fallback = cfg.score_min_fallback, True
        got, cl, cr, n_truth = _labelled(cfg, stems, preds, threshold, with_crops)
    if not len(got):  # nothing detected (an untrained model): the same columns, no rows
        got = pd.DataFrame(columns=["stem", "berry_id", "weight_g", "visible_fraction"])
    tols = list(P1_PCW_TOLERANCES)
    out = {"threshold": float(threshold), "fallback": fallback, "n_images": len(stems), "n_truth": int(n_truth),
           "n_matched": int(len(got)), "detection_rate": 100.0 * len(got) / n_truth if n_truth else float("nan"),
           "density_g_cm3": rho, "trained_on": TRAINED_ON, "methods": methods}
    if len(got):
        both = pd.concat([train.reset_index(drop=True), got], ignore_index=True)
        tr, te = np.arange(len(train)), np.arange(len(train), len(both))
        all_clouds = np.concatenate([clouds[is_train], np.stack(cl)]) if clouds is not None else None
        all_crops = np.concatenate([crops[is_train], np.stack(cr)]) if with_crops and crops is not None else None
        y = got["weight_g"].to_numpy(float)
        for m in methods:
            p, _ = predict_method(m, both, tr, te, cfg, seed=int(cfg.seed), clouds=all_clouds, crops=all_crops)
            got[f"pred_{m}"] = p
            out[m] = {**{f"pcw@{t:.2f}": v for t, v in pcw(p, y, tols).items()}, "mae_g": mae(p, y),
                      "inputs": method_inputs(m, source="detector"), "trained_on": TRAINED_ON}
    else:
        for m in methods:
            got[f"pred_{m}"] = np.zeros(0)
            out[m] = {**{f"pcw@{t:.2f}": float("nan") for t in tols}, "mae_g": float("nan"),
                      "inputs": method_inputs(m, source="detector"), "trained_on": TRAINED_ON}
    out["best"] = max(methods, key=lambda m: np.nan_to_num(out[m]["pcw@0.20"], nan=-1.0)) if methods else None
    ref = table.set_index(["stem", "berry_id"])["revolution_volume_cm3"]
    got["truth_mask_g"] = [ref.get(k, np.nan) * rho for k in zip(got.get("stem", []), got.get("berry_id", []))]
    has_ref = np.isfinite(got["truth_mask_g"].to_numpy(float))
    r = got["truth_mask_g"].to_numpy(float)[has_ref]
    yr = got["weight_g"].to_numpy(float)[has_ref] if len(got) else np.zeros(0)
    out["truth_masks"] = {**{f"pcw@{t:.2f}": v for t, v in pcw(r, yr, tols).items()},
                          "mae_g": mae(r, yr) if has_ref.any() else float("nan"), "n": int(has_ref.sum()),
                          "inputs": method_inputs("revolution", source="annotated")}
    out["berries"] = got
    return out
