"""End to end: the weight of the berries the detector finds, from its predicted masks and
key-points (the detection stage's COCO results on the Dataset-1 test split).

Each predicted instance scoring at least the threshold is matched to a true berry by mask IoU
(:func:`~.data.berry_instances`); a matched berry's weight is its solid of revolution
(:mod:`.revolution`, the axis re-fitted to the predicted mask as under key-point noise) times
the density fitted on the berries of the images *outside* the detection test split (truth
masks, the weight stage's own table). The detection rate (matched / true berries of the test
images) is reported beside the PCW.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..datasets import read_dataset1_sample, sample_stem
from ..io import read_json
from ..papers import P1_PCW_TOLERANCES
from .config import WeightConfig
from .data import berry_instances, load_predictions
from .evaluation import mae, pcw
from .features import berry_revolution
from .revolution import fit_density

__all__ = ["coco_stems", "end_to_end"]


def coco_stems(coco_json: str | Path) -> list[str]:
    """Dataset-1 stems of the images of a COCO file (``images[].file_name``), in file order.

    Raises FileNotFoundError naming the file when it is missing.
    """
    p = Path(coco_json)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: COCO file of the detection test split not found (run the convert stage)")
    return [sample_stem(im["file_name"]) for im in read_json(p).get("images", [])]


def _matched(cfg: WeightConfig, stems: list[str], preds: dict, threshold: float):
    import pandas as pd

    rows, n_truth = [], 0
    for stem in stems:
        smp = read_dataset1_sample(cfg.data_dir, stem, camera=dataclasses.asdict(cfg.camera), rgb=False)
        n_truth += sum(1 for a in smp.annotations if a.get("berry_id") is not None and int(a["berry_id"]) in smp.weights)
        found, _ = berry_instances(smp, instances=preds.get(stem, []), match_iou=cfg.match_iou, score_min=threshold)
        for bid, mask, kp in found:
            if bid not in smp.weights:
                continue
            r = berry_revolution(smp.depth, mask, smp.camera, cfg.revolution, kp, axis_refit=cfg.sweep.axis_refit)
            rows.append({"stem": stem, "berry_id": bid, "weight_g": smp.weights[bid],
                         "pred_volume_cm3": r["revolution_volume_cm3"]})
    return pd.DataFrame(rows, columns=["stem", "berry_id", "weight_g", "pred_volume_cm3"]), n_truth


def end_to_end(cfg: WeightConfig, table) -> dict:
    """PCW of the solid of revolution on the detected berries of the detection test split.

    table : the weight stage's per-berry table (truth masks), for the density (images outside
    the test split) and the same berries' truth-mask reference. The score threshold is
    ``cfg.score_min``, or ``cfg.score_min_fallback`` when fewer than ``cfg.e2e_min_berries``
    berries match at it (a weak detector; ``fallback`` says so).
    Returns {threshold, fallback, n_images, n_truth, n_matched, detection_rate (%), density_g_cm3,
    "pcw@t"..., mae_g, truth_masks {"pcw@t"..., mae_g} (the same berries, truth masks and
    key-points), berries (DataFrame: stem, berry_id, weight_g, pred_g, truth_mask_g)}.
    """
    stems = coco_stems(cfg.predictions_images)
    preds = load_predictions(cfg.predictions, coco_images=cfg.predictions_images)
    test = set(stems)
    train = table[~table["stem"].isin(test)]
    if len(train) == 0:
        raise ValueError(f"{cfg.predictions_images}: every image is in the detection test split; no berry left to fit the density")
    rho = fit_density(train["weight_g"], train["revolution_volume_cm3"])
    threshold, fallback = cfg.score_min, False
    got, n_truth = _matched(cfg, stems, preds, threshold)
    if len(got) < cfg.e2e_min_berries:
        threshold, fallback = cfg.score_min_fallback, True
        got, n_truth = _matched(cfg, stems, preds, threshold)
    got["pred_g"] = got["pred_volume_cm3"] * rho
    ref = table.set_index(["stem", "berry_id"])["revolution_volume_cm3"]
    keys = list(zip(got["stem"], got["berry_id"]))
    got["truth_mask_g"] = [ref.get(k, np.nan) * rho for k in keys]
    tols = list(P1_PCW_TOLERANCES)
    ok = np.isfinite(got["pred_g"].to_numpy(float))
    y, p = got["weight_g"].to_numpy(float), np.where(ok, got["pred_g"].to_numpy(float), float(train["weight_g"].mean()))
    has_ref = np.isfinite(got["truth_mask_g"].to_numpy(float))
    out = {"threshold": float(threshold), "fallback": fallback, "n_images": len(stems), "n_truth": int(n_truth),
           "n_matched": int(len(got)), "detection_rate": 100.0 * len(got) / n_truth if n_truth else float("nan"),
           "density_g_cm3": rho}
    out.update({f"pcw@{t:.2f}": v for t, v in pcw(p, y, tols).items()} if len(got) else
               {f"pcw@{t:.2f}": float("nan") for t in tols})
    out["mae_g"] = mae(p, y) if len(got) else float("nan")
    r = got["truth_mask_g"].to_numpy(float)[has_ref]
    out["truth_masks"] = {**{f"pcw@{t:.2f}": v for t, v in pcw(r, y[has_ref], tols).items()},
                          "mae_g": mae(r, y[has_ref]) if has_ref.any() else float("nan"), "n": int(has_ref.sum())}
    out["berries"] = got
    return out
