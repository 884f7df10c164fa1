"""The evaluation protocol: image-grouped splits, P1's PCW metric, MAE, the tabular models
(P1's Random Forest, an SVR) and the volume x density oracle."""

from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np

from ..papers import P1_PCW_TOLERANCES
from .config import RFConfig, SVRConfig

__all__ = ["image_splits", "pcw", "mae", "fit_predict_tabular", "oracle_predict"]

#: a relative error exactly at a tolerance counts as correct despite float rounding
_TOL_EPS = 1e-12


def image_splits(groups: Sequence, *, seeds: Iterable[int], test_size: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train_idx, test_idx) per seed; rows of one image (group) never straddle the split."""
    from sklearn.model_selection import GroupShuffleSplit

    groups = np.asarray(groups)
    idx = np.arange(len(groups))
    out = []
    for s in seeds:
        gss = GroupShuffleSplit(n_splits=1, test_size=test_size, random_state=int(s))
        tr, te = next(gss.split(idx, groups=groups))
        out.append((tr, te))
    return out


def pcw(pred: np.ndarray, true: np.ndarray, tolerances: Iterable[float] = P1_PCW_TOLERANCES) -> dict[float, float]:
    """Percentage of correct weights: {tol: % of berries with |pred - true| / true <= tol}.

    The default tolerances are those of P1's Fig. 3 (:data:`lab.papers.P1_PCW_TOLERANCES`).

    >>> pcw([10.4, 22.0], [10.0, 20.0], [0.05, 0.10])
    {0.05: 50.0, 0.1: 100.0}
    """
    pred, true = np.asarray(pred, float), np.asarray(true, float)
    if pred.shape != true.shape:
        raise ValueError(f"pred {pred.shape} and true {true.shape} differ in shape")
    if len(true) == 0:
        return {float(t): float("nan") for t in tolerances}
    rel = np.abs(pred - true) / true
    return {float(t): float(100.0 * np.mean(rel <= t + _TOL_EPS)) for t in tolerances}


def mae(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean absolute error, grams.

    >>> mae([1.0, 4.0], [2.0, 2.0])
    1.5
    """
    return float(np.mean(np.abs(np.asarray(pred, float) - np.asarray(true, float))))


def fit_predict_tabular(model: str, X_tr, y_tr, X_te, *, hp: RFConfig | SVRConfig, seed: int):
    """Fit ``rf`` (RandomForestRegressor, ``hp``: :class:`RFConfig`) or ``svr`` (scaled SVR on a
    scaled target, ``hp``: :class:`SVRConfig`); predict. Returns (pred (n_te,), fitted model)."""
    from sklearn.compose import TransformedTargetRegressor
    from sklearn.ensemble import RandomForestRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVR

    if model == "rf":
        m = RandomForestRegressor(n_estimators=hp.n_estimators, max_depth=hp.max_depth,
                                  min_samples_leaf=hp.min_samples_leaf, max_features=hp.max_features,
                                  random_state=int(seed), n_jobs=hp.n_jobs)
    elif model == "svr":
        m = make_pipeline(
            StandardScaler(),
            TransformedTargetRegressor(regressor=SVR(C=hp.C, epsilon=hp.epsilon, gamma=hp.gamma),
                                       transformer=StandardScaler()),
        )
    else:
        raise ValueError(f"unknown model {model!r} (rf or svr)")
    m.fit(np.asarray(X_tr, float), np.asarray(y_tr, float))
    return m.predict(np.asarray(X_te, float)), m


def oracle_predict(volume_te: np.ndarray, density_tr: np.ndarray) -> np.ndarray:
    """The oracle: true volume x mean training density (g); the density spread is its only error.

    >>> oracle_predict([10.0], [0.9, 1.1]).tolist()
    [10.0]
    """
    return np.asarray(volume_te, float) * float(np.nanmean(density_tr))
