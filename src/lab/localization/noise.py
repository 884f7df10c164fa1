"""Table 2 as a function of the detection error, and the error P2's figure implies.

:func:`noise_sweep` simulates the stage's scene at each pixel-noise level (sd per axis, px
of P2's camera, the box centre and the picking point alike) on ``n_seeds`` independent
sets of ``n_targets`` targets; within one set the targets and the unit noise draws are
the same at every level (common random numbers), so each set gives a smooth curve.
:func:`solve_noise` inverts a curve at a target error; :func:`implied_noise` does it for
every set and reports the mean and spread of the noise P2's 4.23 mm implies.

>>> round(solve_noise([0.0, 10.0, 20.0], [1.0, 3.0, 5.0], target=4.0), 6)
15.0
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .config import METHODS, LocalizationConfig
from .simulation import Cameras, simulate
from .tables import TABLE_STATS, error_table

__all__ = ["with_noise", "noise_sweep", "noise_curve", "solve_noise", "implied_noise", "pooled_table"]

#: seed stream of the noise sweep (the other streams: 0 = the stage's scenarios, 1-3 = scene sweeps)
_NOISE_STREAM = 4


def with_noise(params: LocalizationConfig, pixel_noise_px: float, picking_point_noise_px: float) -> LocalizationConfig:
    """``params`` with the detection noise set (sd per axis, px of P2's camera) and switched on."""
    return dataclasses.replace(params, pixel_noise_px=float(pixel_noise_px),
                               picking_point_noise_px=float(picking_point_noise_px),
                               errors=dataclasses.replace(params.errors, pixel_noise=True))


def _seed_sets(params: LocalizationConfig, n_seeds: int) -> list[list[int]]:
    return [[int(params.seed), _NOISE_STREAM, k] for k in range(int(n_seeds))]


def noise_sweep(params: LocalizationConfig, cameras: Cameras, *, noise_px, n_seeds: int,
                progress: bool = False) -> pd.DataFrame:
    """Table 2 per method at every noise level, on each of ``n_seeds`` target sets.

    Returns one row per (seed_set, noise_px, method): the :data:`TABLE_STATS` columns.
    """
    rows = []
    sets = list(enumerate(_seed_sets(params, n_seeds)))
    for k, seed in tqdm(sets, desc="noise sweep", leave=False) if progress else sets:
        for v in noise_px:
            df = simulate(with_noise(params, v, v), cameras, seed=seed)
            tab = error_table(df, tolerance_mm=params.tolerance_mm)
            for meth, r in tab.iterrows():
                rows.append({"seed_set": k, "noise_px": float(v), "method": meth, **{c: float(r[c]) for c in TABLE_STATS}})
    return pd.DataFrame(rows)


def noise_curve(sw: pd.DataFrame) -> pd.DataFrame:
    """The sweep averaged over seed sets: one row per (method, noise_px) with the mean of each
    :data:`TABLE_STATS` column and ``mean_mm_sd``, the spread of the mean error over sets."""
    g = sw.groupby(["method", "noise_px"], sort=False)
    out = g[list(TABLE_STATS)].mean()
    out["mean_mm_sd"] = g["mean_mm"].std(ddof=1)
    out = out.reset_index()
    order = {m: i for i, m in enumerate(METHODS)}
    return out.sort_values(["method", "noise_px"], key=lambda s: s.map(order) if s.name == "method" else s,
                           ignore_index=True)


def solve_noise(noise_px, error_mm, *, target: float) -> float | None:
    """The noise at which a rising error curve first reaches ``target``, linearly
    interpolated between sweep points; None when the curve never brackets it (the target
    lies below the noise-free error or above the largest level's)."""
    x = np.asarray(noise_px, dtype=float)
    y = np.asarray(error_mm, dtype=float)
    if len(x) != len(y) or len(x) < 2 or np.any(np.diff(x) <= 0):
        raise ValueError("solve_noise needs >= 2 strictly increasing noise levels, one error per level")
    if y[0] > target:
        return None
    for j in range(1, len(x)):
        if y[j] >= target:
            if y[j] == y[j - 1]:
                return float(x[j - 1])
            return float(x[j - 1] + (x[j] - x[j - 1]) * (target - y[j - 1]) / (y[j] - y[j - 1]))
    return None


def implied_noise(sw: pd.DataFrame, *, method: str, target_mm: float) -> dict:
    """The noise each seed set's curve of ``method`` needs to give ``target_mm`` mean error.

    Returns {"method", "target_mm", "mean_px", "std_px" (ddof=1 over the sets that bracket
    it), "rms_px_mean" (the same as a Euclidean rms error, mean_px * sqrt(2)), "per_seed",
    "n_seeds", "n_bracketed"}; mean/std are None when fewer than two sets bracket it.
    """
    per = []
    for _, g in sw[sw.method == method].groupby("seed_set", sort=True):
        g = g.sort_values("noise_px")
        per.append(solve_noise(g["noise_px"].to_numpy(), g["mean_mm"].to_numpy(), target=target_mm))
    ok = [v for v in per if v is not None]
    mean = float(np.mean(ok)) if len(ok) >= 2 else None
    std = float(np.std(ok, ddof=1)) if len(ok) >= 2 else None
    return {"method": method, "target_mm": float(target_mm), "mean_px": mean, "std_px": std,
            "rms_px_mean": None if mean is None else mean * math.sqrt(2.0),
            "per_seed": per, "n_seeds": len(per), "n_bracketed": len(ok)}


def pooled_table(params: LocalizationConfig, cameras: Cameras, *, pixel_noise_px: float,
                 picking_point_noise_px: float, n_seeds: int) -> pd.DataFrame:
    """Table 2 per method at one noise setting, pooled over the sweep's ``n_seeds`` target
    sets (the same targets as :func:`noise_sweep`)."""
    p = with_noise(params, pixel_noise_px, picking_point_noise_px)
    df = pd.concat([simulate(p, cameras, seed=s) for s in _seed_sets(params, n_seeds)], ignore_index=True)
    return error_table(df, tolerance_mm=params.tolerance_mm)
