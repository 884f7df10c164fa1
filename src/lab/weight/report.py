"""The weight notebook's remaining work: the PCW curves it draws, the occlusion split, the
error per depth / weight bin, the Fig. 2-like berry examples and the stage's closing checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..datasets import read_dataset1_sample
from ..masks import segmentation_to_mask
from ..papers import P1_PCW_TOLERANCES, P1_WEIGHT_PCW
from ..params import to_dict
from .ablation import split_summary
from .config import WeightConfig
from .features import berry_geometry
from .tables import split_table

__all__ = ["ERROR_BIN_METHODS", "pcw_plot_series", "occlusion_split", "median_error_by_bin", "figure2_examples",
           "check_weight_stage"]

#: the methods :func:`median_error_by_bin` shows, in this order, where the ablation ran them
ERROR_BIN_METHODS = ("revolution", "revolution_rf", "rf_p1_pca_revolution", "rf_p1_pca", "rf_p1", "pointnet")


def pcw_plot_series(summary: dict, tolerances=P1_PCW_TOLERANCES, p1_method: str = "rf_p1_pca"):
    """``(series, p1)`` to draw the PCW curves: ``series`` ``{method: (tolerances, means, sds)}``
    from :func:`summarise`' dict, ``p1`` ``(tolerances, PCW)`` of P1's ``p1_method``
    (:data:`lab.papers.P1_WEIGHT_PCW`)."""
    tols = list(tolerances)
    series = {m: (tols, [s[f"pcw@{t:.2f}"]["mean"] for t in tols], [s[f"pcw@{t:.2f}"]["std"] for t in tols])
              for m, s in summary.items()}
    p1 = P1_WEIGHT_PCW[p1_method]
    return series, (list(p1), list(p1.values()))


def occlusion_split(table: pd.DataFrame, predictions: pd.DataFrame, cfg: WeightConfig):
    """``(occlusion, shown)``: :func:`split_summary` of the berries visible below
    ``cfg.occluded_below`` ("occluded") and the others, with ``n_occluded`` added (the
    metrics' ``occlusion`` entry), and its :func:`split_table` with an ``n_occluded`` column."""
    occluded = table["visible_fraction"].to_numpy() < cfg.occluded_below
    occ = split_summary(predictions, {"occluded": occluded, "unoccluded": ~occluded}, cfg.methods)
    n = int(occluded.sum())
    shown = split_table(occ)
    shown[("n_occluded", "")] = n  # what .assign(n_occluded=n) made, without pandas' deprecated padding
    return {**occ, "n_occluded": n}, shown


def median_error_by_bin(predictions: pd.DataFrame, table: pd.DataFrame, methods, *,
                        keys=("distance_m", "true"), n_bins: int = 6) -> dict:
    """``{key: {method: (bin mid-points, median |error| / true)}}``: each prediction's relative
    error binned by ``key`` (a column of the predictions or, joined on ``row``, of the table:
    ``distance_m`` the median berry depth, ``true`` the true weight) into ``n_bins`` quantile
    bins of all predictions, for the methods of :data:`ERROR_BIN_METHODS` in ``methods``."""
    pr = predictions.copy()
    pr["rel_err"] = (pr["pred"] - pr["true"]).abs() / pr["true"]
    pr = pr.join(table[["distance_m", "true_distance_m", "volume_cm3", "visible_fraction"]], on="row")
    shown = [m for m in ERROR_BIN_METHODS if m in methods]
    out = {}
    for key in keys:
        bins = np.quantile(pr[key], np.linspace(0, 1, n_bins + 1))
        out[key] = {}
        for m in shown:
            g = pr[pr["method"] == m]
            b = g.groupby(pd.cut(g[key], bins, include_lowest=True), observed=True)["rel_err"].median()
            out[key][m] = ([iv.mid for iv in b.index], b.values)
    return out


def figure2_examples(cfg: WeightConfig, table: pd.DataFrame) -> list[dict]:
    """One berry (the first of the table) of each of the first ``cfg.fig2_berries`` images, for
    a P1 Fig. 2-like figure: ``stem``, ``berry_id``, its masked ``depth`` (NaN outside) and
    ``rgb`` cropped to the mask plus 5 px, and of :func:`berry_geometry` in mm: ``points``
    (the cloud), ``hull`` (vertices), ``triangles``, ``axis_segment`` (3, 2: centre -/+ 2.5 sd
    along the principal axis), ``sd_mm``, ``hull_volume_cm3``."""
    out = []
    for stem in sorted(table["stem"].unique())[: cfg.fig2_berries]:
        smp = read_dataset1_sample(cfg.data_dir, stem, camera=to_dict(cfg.camera))
        bid = int(table.loc[table["stem"] == stem, "berry_id"].iloc[0])
        ann = next(a for a in smp.annotations if a.get("berry_id") == bid)
        mask = segmentation_to_mask(ann["segmentation"], smp.height, smp.width)
        g = berry_geometry(smp.depth, mask, smp.camera, cfg=cfg.features, rev=cfg.revolution, seed=cfg.seed,
                           keypoints=ann["keypoints"])
        ys, xs = np.nonzero(mask)
        y0, y1, x0, x1 = ys.min() - 5, ys.max() + 6, xs.min() - 5, xs.max() + 6
        c0, a = g["centre"] * 1000, g["axis"] * 2.5 * g["sd_m"] * 1000
        out.append({"stem": stem, "berry_id": bid,
                    "depth": np.where(mask & (smp.depth > 0), smp.depth, np.nan)[y0:y1, x0:x1],
                    "rgb": (smp.rgb * mask[..., None])[y0:y1, x0:x1],
                    "points": g["points"] * 1000, "hull": g["hull_vertices"] * 1000, "triangles": g["hull_triangles"],
                    "axis_segment": np.c_[c0 - a, c0 + a], "sd_mm": g["sd_m"] * 1000,
                    "hull_volume_cm3": g["features"]["hull_volume_cm3"]})
    return out


def check_weight_stage(cfg: WeightConfig, data, summary: dict, *, best: str, effect: dict, e2e: dict,
                       curve_files) -> None:
    """The stage's closing checks; AssertionError saying which otherwise.

    The metrics file and the PCW curve files exist; every method's PCW lies in 0..100 %; the
    table has berries, one cloud each, and every weight; the PCA effect is finite and in
    -100..100 points; the oracle's PCW@0.30 is within 5 points of the best method's; the best
    camera-only method is a real method, not the oracle; more than 95 % of the berries have a
    solid-of-revolution volume; the end-to-end detection rate lies in 0..100 % and matches at
    most the truth berries.

    data : :func:`extract_dataset`; summary : :func:`summarise`; effect : :func:`pca_effect`;
    e2e : :func:`end_to_end`; curve_files : :func:`write_pcw_curves`.
    """
    tab = data.table
    if not (Path(cfg.metrics).is_file() and all(Path(p).is_file() for p in curve_files)):
        raise AssertionError(f"{cfg.metrics} or a PCW curve file is missing")
    pcws = {(m, t): summary[m][f"pcw@{t:.2f}"]["mean"] for m in cfg.methods for t in P1_PCW_TOLERANCES}
    if not all(0.0 <= v <= 100.0 for v in pcws.values()):
        raise AssertionError(pcws)
    if not (len(tab) > 0 and data.clouds.shape[0] == len(tab) and tab["weight_g"].notna().all()):
        raise AssertionError(f"{len(tab)} berries, {data.clouds.shape[0]} clouds, or a weight missing")
    if not (np.isfinite(effect["mean"]) and -100 <= effect["mean"] <= 100):
        raise AssertionError(f"PCA effect {effect['mean']} not a finite number of points")
    if "oracle" in summary and not (summary["oracle"]["pcw@0.30"]["mean"]
                                    >= max(s["pcw@0.30"]["mean"] for s in summary.values()) - 5):
        raise AssertionError("the oracle's PCW@0.30 is more than 5 points below the best method's")
    if not (best in summary and best != "oracle" and tab["revolution_volume_cm3"].notna().mean() > 0.95):
        raise AssertionError(f"best camera-only method {best!r}, or 5 % or more berries without a revolution volume")
    if not (0 <= e2e["detection_rate"] <= 100 and e2e["n_matched"] <= e2e["n_truth"]):
        raise AssertionError(f"end to end: detection rate {e2e['detection_rate']}, "
                             f"{e2e['n_matched']} matched of {e2e['n_truth']}")
