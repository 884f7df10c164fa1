"""Table 2 / Table 4 summaries of simulated targets, sweeps of one scene variable, crossovers."""

from __future__ import annotations

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from .config import METHODS, LocalizationConfig
from .simulation import Cameras, simulate

__all__ = ["TABLE_STATS", "error_table", "sweep", "sweep_wide", "crossover", "SWEEP_VARIABLES"]

SWEEP_VARIABLES = ("distance_mm", "angle_deg", "off_plane_mm")
#: the Table 2 figures a sweep keeps per value and method
TABLE_STATS = ("mean_mm", "std_mm", "max_mm", "min_mm", "success_rate")


def error_table(df: pd.DataFrame, *, tolerance_mm: float) -> pd.DataFrame:
    """Table 2 (+ Table 4) per method: mean / std / max / min of the Euclidean error (mm),
    success within ``tolerance_mm`` for the vision error and for the arm error.

    std is the sample standard deviation (ddof=1).
    """
    out = {}
    for meth, g in df.groupby("method", sort=False):
        e, a = g["error_mm"].to_numpy(), g["arm_error_mm"].to_numpy()
        ok = np.isfinite(e)
        out[meth] = {
            "mean_mm": float(np.mean(e[ok])),
            "std_mm": float(np.std(e[ok], ddof=1)) if ok.sum() > 1 else 0.0,
            "max_mm": float(np.max(e[ok])),
            "min_mm": float(np.min(e[ok])),
            "median_mm": float(np.median(e[ok])),
            "n": int(len(e)),
            "n_success": int(np.sum(e <= tolerance_mm)),
            "success_rate": float(np.mean(e <= tolerance_mm)),
            "arm_mean_mm": float(np.mean(a[ok])),
            "arm_max_mm": float(np.max(a[ok])),
            "arm_n_success": int(np.sum(a <= tolerance_mm)),
            "arm_success_rate": float(np.mean(a <= tolerance_mm)),
        }
    return pd.DataFrame(out).T.loc[[m for m in METHODS if m in out]]


def sweep(
    params: LocalizationConfig, cameras: Cameras, variable: str, values, *, seed: int, repeats: int, progress: bool = False
) -> pd.DataFrame:
    """Error against one variable (``distance_mm``, ``angle_deg`` or ``off_plane_mm``),
    the others drawn from their params ranges; ``repeats`` x ``n_targets`` targets per value.

    Returns one row per (value, method): variable, value, method, mean_mm, std_mm,
    max_mm, min_mm, success_rate.
    """
    if variable not in SWEEP_VARIABLES:
        raise ValueError(f"cannot sweep {variable!r} (distance_mm, angle_deg or off_plane_mm)")
    code = {"distance_mm": 1, "angle_deg": 2, "off_plane_mm": 3}[variable]
    rows = []
    values = list(values)
    it = tqdm(list(enumerate(values)), desc=f"sweep {variable}", leave=False) if progress else enumerate(values)
    for k, v in it:
        n = int(params.n_targets) * int(repeats)
        df = simulate(params, cameras, seed=[int(seed), code, k], n=n, **{variable: float(v)})
        tab = error_table(df, tolerance_mm=params.tolerance_mm)
        for meth, r in tab.iterrows():
            rows.append({"variable": variable, "value": float(v), "method": meth, **{c: float(r[c]) for c in TABLE_STATS}})
    return pd.DataFrame(rows)


def sweep_wide(sw: pd.DataFrame, *, stat: str = "mean_mm") -> pd.DataFrame:
    """One column per method (the shape ``dvc plots`` draws as one curve per column)."""
    var = sw["variable"].iloc[0]
    wide = sw.pivot(index="value", columns="method", values=stat)[[m for m in METHODS if m in set(sw["method"])]]
    wide.columns.name = None
    return wide.reset_index().rename(columns={"value": var})


def crossover(sw: pd.DataFrame, *, worse: str, better: str) -> float | None:
    """First swept value where ``better`` has a lower mean error than ``worse``, linearly
    interpolated between sweep points; None if it never does (0th value if from the start)."""
    a = sw[sw.method == worse].sort_values("value")
    b = sw[sw.method == better].sort_values("value")
    x = a["value"].to_numpy()
    d = a["mean_mm"].to_numpy() - b["mean_mm"].to_numpy()  # > 0: better wins
    if d[0] > 0:
        return float(x[0])
    for j in range(1, len(x)):
        if d[j] > 0:
            return float(x[j - 1] + (x[j] - x[j - 1]) * (-d[j - 1]) / (d[j] - d[j - 1]))
    return None
