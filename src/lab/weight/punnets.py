"""Punnet sorting with estimated weights (P1 Sect. IV-B's use case): a greedy picker that
closes a punnet once its estimated total reaches the label, against true-weight and
weight-blind sorting on the same berry stream."""

from __future__ import annotations

import numpy as np

__all__ = ["sort_punnets", "punnet_comparison", "compare_punnets"]

#: grams below the label still counted as reaching it (float sums)
_EPS_G = 1e-9


def sort_punnets(est: np.ndarray, true: np.ndarray, *, label_g: float, margin: float) -> dict[str, float]:
    """Greedy picker: berries arrive in the given order; each goes into the open punnet,
    which is closed as soon as its *estimated* total reaches ``label_g * (1 + margin)``.

    est, true : (N,) g. The last, unfinished punnet is discarded (counted). Returns
    n_punnets, underweight_share (% of punnets whose true total < label), giveaway_g
    (mean true excess over the label of the punnets at or above it), mean_total_g,
    berries_per_punnet, leftover_berries.
    """
    est, true = np.asarray(est, float), np.asarray(true, float)
    target = label_g * (1.0 + margin)
    totals, counts = [], []
    e_sum = t_sum = 0.0
    k = 0
    for e, t in zip(est, true):
        e_sum += e
        t_sum += t
        k += 1
        if e_sum >= target - _EPS_G:
            totals.append(t_sum)
            counts.append(k)
            e_sum = t_sum = 0.0
            k = 0
    totals_a = np.asarray(totals)
    if len(totals_a) == 0:
        return {"n_punnets": 0, "underweight_share": float("nan"), "giveaway_g": float("nan"),
                "mean_total_g": float("nan"), "berries_per_punnet": float("nan"), "leftover_berries": k}
    ok = totals_a >= label_g - _EPS_G
    return {
        "n_punnets": int(len(totals_a)),
        "underweight_share": float(100.0 * np.mean(~ok)),
        "giveaway_g": float(np.mean(totals_a[ok] - label_g)) if ok.any() else 0.0,
        "mean_total_g": float(totals_a.mean()),
        "berries_per_punnet": float(np.mean(counts)),
        "leftover_berries": int(k),
    }


def punnet_comparison(est: np.ndarray, true: np.ndarray, *, mean_weight_g: float, label_g: float,
                      margin: float, n_stream: int, seed: int) -> dict[str, dict]:
    """Estimated-weight vs true-weight vs weight-blind sorting on one berry stream.

    The stream is ``n_stream`` berries drawn with replacement from (est, true) pairs.
    Weight-blind = the same greedy rule with every berry assumed to weigh
    ``mean_weight_g`` (a fixed count per punnet).
    """
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(true), int(n_stream))
    e, t = np.asarray(est, float)[i], np.asarray(true, float)[i]
    return {
        "estimated": sort_punnets(e, t, label_g=label_g, margin=margin),
        "true": sort_punnets(t, t, label_g=label_g, margin=0.0),
        "blind": sort_punnets(np.full_like(t, mean_weight_g), t, label_g=label_g, margin=margin),
    }


def compare_punnets(predictions, methods, *, mean_weight_g: float, label_g: float, margin: float,
                    n_stream: int, seed: int) -> dict[str, dict]:
    """:func:`punnet_comparison` of each method's predictions (DataFrame with method, pred,
    true; the methods absent from it are left out) -> {method: estimated-weight result,
    ..., "true_weight": ..., "weight_blind": ...} (the last two from the last method's stream)."""
    out: dict[str, dict] = {}
    cmp = None
    for m in methods:
        g = predictions[predictions["method"] == m]
        if len(g) == 0:
            continue
        cmp = punnet_comparison(g["pred"].to_numpy(), g["true"].to_numpy(), mean_weight_g=mean_weight_g,
                                label_g=label_g, margin=margin, n_stream=n_stream, seed=seed)
        out[m] = cmp["estimated"]
    if cmp is not None:
        out["true_weight"], out["weight_blind"] = cmp["true"], cmp["blind"]
    return out
