"""The ablation: every method on every seed's image split, its summary over seeds, the
paired PCA effect (P1's headline), the PCW curves and the comparison with P1's figures."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Iterable

import numpy as np

from ..io import atomic_path, write_json
from ..papers import P1_PCW_TOLERANCES, P1_WEIGHT_PCW
from .config import WeightConfig
from .data import WeightData
from .deep import train_predict_cnn, train_predict_pointnet
from .features import FEATURE_SETS, feature_columns
from .data import sweep_columns
from .evaluation import fit_predict_tabular, image_splits, mae, oracle_predict, pcw
from .revolution import fit_density

__all__ = ["DEEP_METHODS", "VOLUME_METHODS", "CAMERA_ONLY_EXCLUDED", "run_ablation", "predict_method", "volume_predict",
           "residual_predict", "summarise",
           "best_camera_only", "noise_sweep", "split_summary", "pca_effect", "pcw_curves", "write_pcw_curves",
           "p1_comparison"]

#: the methods that train a network (run on the first ``deep_seeds`` splits only)
DEEP_METHODS = ("pointnet", "cnn")
#: stand-alone volume x density methods: the volume column each one uses
VOLUME_METHODS = {"revolution": "revolution_volume_cm3", "revolution_nokp": "revolution_nokp_volume_cm3"}
#: methods that use the generator's truth (not a camera estimate)
CAMERA_ONLY_EXCLUDED = ("oracle",)


def _tol_key(t: float) -> str:
    return f"pcw@{t:.2f}"


def run_ablation(data: WeightData, cfg: WeightConfig, *, progress: bool) -> dict:
    """Every method of ``cfg.methods`` on every seed's image split (``cfg.seeds``, ``cfg.test_size``).

    Methods: ``rf_<set>`` / ``svr_<set>`` with <set> in :data:`~lab.weight.FEATURE_SETS`,
    ``revolution`` / ``revolution_nokp`` (the solid of revolution about the key-point axis /
    the mask's own axis, x one density fitted on the training split, :data:`VOLUME_METHODS`),
    ``revolution_rf`` (that weight corrected by a Random Forest on the ``revolution_cues``
    features, :func:`residual_predict`),
    ``pointnet``, ``cnn`` (on the first ``cfg.deep_seeds`` splits; null: all), ``oracle``.
    Returns {"predictions": DataFrame (seed, method, row, pred, true), "importances":
    DataFrame (seed, feature, importance) of rf_p1_pca, "seconds": {method: s}}.
    """
    import pandas as pd
    from tqdm.auto import tqdm

    df = data.table
    y = df["weight_g"].to_numpy(float)
    splits = image_splits(df["stem"].to_numpy(), seeds=cfg.seeds, test_size=cfg.test_size)
    recs, imps, secs = [], [], {}
    n_deep = len(splits) if cfg.deep_seeds is None else cfg.deep_seeds
    for i, (seed, (tr, te)) in enumerate(tqdm(list(zip(cfg.seeds, splits)), disable=not progress, desc="seeds")):
        for m in cfg.methods:
            if m in DEEP_METHODS and i >= n_deep:
                continue
            t0 = time.perf_counter()
            pred, model = predict_method(m, df, tr, te, cfg, seed=seed, clouds=data.clouds, crops=data.crops)
            if m == "rf_p1_pca":
                cols = feature_columns("p1_pca")
                imps += [{"seed": seed, "feature": c, "importance": v} for c, v in zip(cols, model.feature_importances_)]
            secs[m] = secs.get(m, 0.0) + time.perf_counter() - t0
            recs.append(pd.DataFrame({"seed": seed, "method": m, "row": te, "pred": pred, "true": y[te]}))
    return {"predictions": pd.concat(recs, ignore_index=True), "importances": pd.DataFrame(imps), "seconds": secs}


def predict_method(m: str, df, tr: np.ndarray, te: np.ndarray, cfg: WeightConfig, *, seed: int, clouds=None,
                   crops=None):
    """One method of ``cfg.methods`` trained on rows ``tr`` of the per-berry table ``df`` and
    applied to rows ``te`` -> (predictions (len(te),) g, the fitted tabular model or None).

    clouds / crops : (N, P, 3) / (N, 4, s, s) arrays over ``df``'s rows, for ``pointnet`` /
    ``cnn``. The rows may come from different inputs (end to end: training rows from annotated
    masks, test rows from the detector's): the method reads only the columns it names.
    """
    y = df["weight_g"].to_numpy(float)
    if m == "oracle":
        return oracle_predict(df["volume_cm3"].to_numpy(float)[te], df["density_g_cm3"].to_numpy(float)[tr]), None
    if m in VOLUME_METHODS:
        return volume_predict(df[VOLUME_METHODS[m]].to_numpy(float), y, tr, te), None
    if m == "revolution_rf":
        X = np.nan_to_num(df[feature_columns("revolution_cues")].to_numpy(float))
        return residual_predict(df["revolution_volume_cm3"].to_numpy(float), X, y, tr, te, hp=cfg.rf, seed=seed), None
    if m == "pointnet":
        if clouds is None:
            raise ValueError("method 'pointnet' needs the berries' clouds")
        return train_predict_pointnet(clouds[tr], y[tr], clouds[te], hp=cfg.pointnet, seed=seed), None
    if m == "cnn":
        if crops is None:
            raise ValueError("method 'cnn' needs crops (extracted when 'cnn' is in weight.methods)")
        return train_predict_cnn(crops[tr], y[tr], crops[te], hp=cfg.cnn, seed=seed), None
    kind, _, fset = m.partition("_")
    if kind not in ("rf", "svr") or fset not in FEATURE_SETS:
        raise ValueError(f"unknown method {m!r}")
    X = df[feature_columns(fset)].to_numpy(float)
    return fit_predict_tabular(kind, X[tr], y[tr], X[te], hp=getattr(cfg, kind), seed=seed)


def volume_predict(volume_cm3: np.ndarray, weight_g: np.ndarray, tr: np.ndarray, te: np.ndarray) -> np.ndarray:
    """Weight (g) of the test rows: volume x the density fitted on the training rows
    (:func:`~.revolution.fit_density`); a test berry without a volume gets the training mean weight.

    >>> volume_predict(np.array([10.0, 20.0, np.nan]), np.array([11.0, 22.0, 5.0]), np.array([0, 1]), np.array([1, 2])).tolist()
    [22.0, 16.5]
    """
    rho = fit_density(weight_g[tr], volume_cm3[tr])
    pred = volume_cm3[te] * rho
    return np.where(np.isfinite(pred), pred, float(np.mean(weight_g[tr])))


def residual_predict(volume_cm3: np.ndarray, X: np.ndarray, weight_g: np.ndarray, tr: np.ndarray, te: np.ndarray, *,
                     hp, seed: int) -> np.ndarray:
    """The solid of revolution corrected by a Random Forest: weight = volume x density (fitted on
    the training rows, :func:`volume_predict`) x exp(RF(X)), the RF (``hp``: :class:`RFConfig`)
    trained on the training rows' log(true / volume-based weight) -- it learns what occlusion
    and frame cuts take from the volume, from the camera-side cues in X ((N, F))."""
    base = volume_predict(volume_cm3, weight_g, np.arange(len(weight_g))[tr], np.arange(len(weight_g)))
    resid, _ = fit_predict_tabular("rf", X[tr], np.log(weight_g[tr] / base[tr]), X[te], hp=hp, seed=seed)
    return base[te] * np.exp(resid)


def best_camera_only(summary: dict[str, dict], *, tolerance: float = 0.20) -> str:
    """The method of highest mean PCW@``tolerance`` that is not the oracle (ties: the first).

    >>> best_camera_only({"a": {"pcw@0.20": {"mean": 80.0}}, "oracle": {"pcw@0.20": {"mean": 99.0}},
    ...                   "b": {"pcw@0.20": {"mean": 90.0}}})
    'b'
    """
    cands = [m for m in summary if m not in CAMERA_ONLY_EXCLUDED]
    if not cands:
        raise ValueError("no camera-only method in the summary")
    return max(cands, key=lambda m: summary[m][_tol_key(tolerance)]["mean"])


def noise_sweep(table, cfg: WeightConfig, tolerances: Iterable[float] = P1_PCW_TOLERANCES) -> dict:
    """The solid of revolution (x density fitted per training split) under each sweep setting
    (the ``rev_*`` columns of :func:`~.data.sweep_columns`), on ``cfg.seeds``' image splits
    -> {"keypoint_px": {"<px>": summary}, "mask_px": {"<px>": summary}, "revolution_rf":
    {"keypoint_px": {...}, "mask_px": {...}}}, a summary as in :func:`summarise`.

    ``revolution_rf`` under noise: the Random Forest correction (trained per split) of the noisy
    volume, its cues those of the clean inputs but the volume (the other cues are not re-computed
    under noise)."""
    import pandas as pd

    y = table["weight_g"].to_numpy(float)
    splits = image_splits(table["stem"].to_numpy(), seeds=cfg.seeds, test_size=cfg.test_size)
    cols = sweep_columns(cfg)
    keys = ([("keypoint_px", f"{p:g}") for p in cfg.sweep.keypoint_px]
            + [("mask_px", f"{p:+d}") for p in cfg.sweep.mask_px])
    out: dict[str, dict] = {"keypoint_px": {}, "mask_px": {}, "revolution_rf": {"keypoint_px": {}, "mask_px": {}}}
    cue_cols = feature_columns("revolution_cues")
    X0 = np.nan_to_num(table[cue_cols].to_numpy(float))
    vcol = cue_cols.index("revolution_volume_cm3")
    for (group, key), col in zip(keys, cols):
        v = table[col].to_numpy(float)
        recs = [pd.DataFrame({"seed": seed, "method": col, "pred": volume_predict(v, y, tr, te), "true": y[te]})
                for seed, (tr, te) in zip(cfg.seeds, splits)]
        out[group][key] = summarise(pd.concat(recs, ignore_index=True), tolerances)[col]
        X = X0.copy()
        X[:, vcol] = np.nan_to_num(v)
        recs = [pd.DataFrame({"seed": seed, "method": col, "true": y[te],
                              "pred": residual_predict(v, X, y, tr, te, hp=cfg.rf, seed=seed)})
                for seed, (tr, te) in zip(cfg.seeds, splits)]
        out["revolution_rf"][group][key] = summarise(pd.concat(recs, ignore_index=True), tolerances)[col]
    return out


def split_summary(predictions, groups: dict[str, np.ndarray], methods: Iterable[str],
                  tolerances: Iterable[float] = P1_PCW_TOLERANCES) -> dict[str, dict]:
    """{group: {method: summary}}: :func:`summarise` of the prediction rows whose table row is in
    each group (``groups``: name -> (N,) bool over the table's rows)."""
    out = {}
    for name, sel in groups.items():
        rows = np.flatnonzero(np.asarray(sel, bool))
        p = predictions[predictions["row"].isin(rows) & predictions["method"].isin(list(methods))]
        out[name] = summarise(p, tolerances)
    return out


def summarise(predictions, tolerances: Iterable[float] = P1_PCW_TOLERANCES) -> dict[str, dict]:
    """{method: {"pcw@t": {mean, std}, ..., "mae_g": {mean, std}}} over seeds (std: ddof 1)."""
    out: dict[str, dict] = {}
    tols = list(tolerances)
    for m, g in predictions.groupby("method", sort=False):
        per = []
        for _, s in g.groupby("seed"):
            r = pcw(s["pred"].to_numpy(), s["true"].to_numpy(), tols)
            per.append([r[t] for t in tols] + [mae(s["pred"], s["true"])])
        a = np.asarray(per)
        sd = a.std(axis=0, ddof=1) if len(a) > 1 else np.zeros(a.shape[1])
        keys = [_tol_key(t) for t in tols] + ["mae_g"]
        out[m] = {k: {"mean": float(mu), "std": float(s)} for k, mu, s in zip(keys, a.mean(axis=0), sd)}
    return out


def pca_effect(predictions, *, with_pca: str = "rf_p1_pca", without: str = "rf_p1", tolerance: float = 0.20) -> dict:
    """P1's ablation, paired by split: PCW@``tolerance`` of ``with_pca`` minus that of ``without``
    on each seed's test set -> {"mean", "std" (ddof 1; NaN with one seed), "n_seeds", "per_seed"
    {seed: points}}. Both methods share every split, so the pairing removes the split's luck.

    >>> import pandas as pd
    >>> p = pd.DataFrame({"seed": [0, 0, 1, 1], "method": ["a", "b"] * 2,
    ...                   "pred": [1.0, 2.0, 1.0, 1.0], "true": [1.0, 1.0, 1.0, 1.0]})
    >>> pca_effect(p, with_pca="a", without="b")["mean"]
    50.0
    """
    per = {}
    for seed, g in predictions.groupby("seed"):
        a, b = g[g["method"] == with_pca], g[g["method"] == without]
        if len(a) and len(b):
            per[int(seed)] = (pcw(a["pred"].to_numpy(), a["true"].to_numpy(), [tolerance])[tolerance]
                              - pcw(b["pred"].to_numpy(), b["true"].to_numpy(), [tolerance])[tolerance])
    if not per:
        raise ValueError(f"no seed has both {with_pca!r} and {without!r}")
    d = np.asarray(list(per.values()))
    return {"mean": float(d.mean()), "std": float(d.std(ddof=1)) if len(d) > 1 else float("nan"),
            "n_seeds": len(d), "per_seed": per}


def pcw_curves(summary: dict[str, dict], tolerances: Iterable[float] = P1_PCW_TOLERANCES):
    """The PCW curves (P1 Fig. 3): DataFrame, one row per tolerance, a mean-PCW column per method."""
    import pandas as pd

    tols = list(tolerances)
    wide = {"tolerance": tols}
    for m, s in summary.items():
        wide[m] = [s[_tol_key(t)]["mean"] for t in tols]
    return pd.DataFrame(wide)


def write_pcw_curves(curves, plots_dir: str | Path) -> list[Path]:
    """Write ``pcw_curves.csv`` (the DVC plot) and ``pcw_curves.json`` (records) into ``plots_dir``."""
    plots_dir = Path(plots_dir)
    plots_dir.mkdir(parents=True, exist_ok=True)
    csv = plots_dir / "pcw_curves.csv"
    with atomic_path(csv) as tmp:
        curves.to_csv(tmp, index=False)
    js = write_json(plots_dir / "pcw_curves.json", curves.to_dict(orient="records"))
    return [csv, Path(js)]


def p1_comparison(summary: dict[str, dict]):
    """The lab's PCW (mean ± std over seeds) beside P1's (:data:`lab.papers.P1_WEIGHT_PCW`):
    DataFrame indexed by method; P1's methods the lab does not run are ``(P1 only) <name>`` rows."""
    import pandas as pd

    p1_tols = sorted({t for v in P1_WEIGHT_PCW.values() for t in v})
    rows = []
    for m, s in summary.items():
        r = {"method": m, **{k: f"{v['mean']:.2f} ± {v['std']:.2f}" for k, v in s.items()}}
        r.update({f"P1 {_tol_key(t)}": P1_WEIGHT_PCW.get(m, {}).get(t, "") for t in p1_tols})
        rows.append(r)
    for name, v in P1_WEIGHT_PCW.items():
        if name not in summary:
            rows.append({"method": f"(P1 only) {name}", **{f"P1 {_tol_key(t)}": v.get(t, "") for t in p1_tols}})
    return pd.DataFrame(rows).set_index("method").fillna("")
