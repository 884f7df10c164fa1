"""The report's small tables: the noise sweep beside the oracle, the occlusion split, the
end-to-end figure and its note (pure functions of the summaries, so the notebook stays thin)."""

from __future__ import annotations

__all__ = ["TABLE_KEYS", "sweep_table", "split_table", "end_to_end_note", "end_to_end_table"]

#: the columns of every small table
TABLE_KEYS = ("pcw@0.05", "pcw@0.10", "pcw@0.20", "mae_g")


def sweep_table(sweep: dict, oracle: dict):
    """DataFrame indexed by (sweep, setting): the solid of revolution's rows, then ``revolution_rf``'s
    (``"<sweep> revolution_rf"``, where the sweep has them), then ("oracle", ""): mean PCW / MAE of
    :data:`TABLE_KEYS`.

    >>> s = {"pcw@0.05": {"mean": 1.0}, "pcw@0.10": {"mean": 2.0}, "pcw@0.20": {"mean": 3.0}, "mae_g": {"mean": 4.0}}
    >>> sweep_table({"keypoint_px": {"0": s}, "mask_px": {}, "revolution_rf": {"keypoint_px": {"0": s}, "mask_px": {}}}, s).shape
    (3, 4)
    """
    import pandas as pd

    groups = ("keypoint_px", "mask_px")
    rows = {(g, k): {t: v[t]["mean"] for t in TABLE_KEYS} for g in groups for k, v in sweep.get(g, {}).items()}
    rf = sweep.get("revolution_rf", {})
    rows.update({(f"{g} revolution_rf", k): {t: v[t]["mean"] for t in TABLE_KEYS}
                 for g in groups for k, v in rf.get(g, {}).items()})
    rows[("oracle", "")] = {t: oracle[t]["mean"] for t in TABLE_KEYS}
    return pd.DataFrame(rows).T


def split_table(split: dict, tolerances=("pcw@0.05", "pcw@0.20")):
    """DataFrame, one row per method, columns (group, pcw@t) of :func:`~.ablation.split_summary`'s result."""
    import pandas as pd

    return pd.DataFrame({(g, t): {m: s[t]["mean"] for m, s in split[g].items()} for g in split for t in tolerances})


def end_to_end_note(e2e: dict, *, score_min: float, min_berries: int) -> str:
    """One line for the report: the threshold used (and why), detection rate, the best method's PCW@0.2.

    >>> print(end_to_end_note({"fallback": True, "threshold": 0.3, "detection_rate": 50.0, "n_matched": 2, "n_truth": 4,
    ...                        "n_images": 1, "best": "revolution", "revolution": {"pcw@0.20": 100.0},
    ...                        "truth_masks": {"pcw@0.20": 100.0}}, score_min=0.5, min_berries=20))
    NOTE: fewer than 20 berries matched at score 0.5 (a weak detector); this figure uses the lower threshold 0.3. Detection rate 50.0 % (2 / 4 berries, 1 images); camera only, best method revolution: PCW@0.2 100.0 % on detected berries (same berries, annotated masks and key-points, solid of revolution: 100.0 %)
    """
    head = (f"NOTE: fewer than {min_berries} berries matched at score {score_min:g} (a weak detector); this figure uses "
            f"the lower threshold {e2e['threshold']:g}" if e2e["fallback"] else f"score threshold {e2e['threshold']:g}")
    best = e2e["best"]
    return (f"{head}. Detection rate {e2e['detection_rate']:.1f} % ({e2e['n_matched']} / {e2e['n_truth']} berries, "
            f"{e2e['n_images']} images); camera only, best method {best}: PCW@0.2 {e2e[best]['pcw@0.20']:.1f} % on "
            f"detected berries (same berries, annotated masks and key-points, solid of revolution: "
            f"{e2e['truth_masks']['pcw@0.20']:.1f} %)")


def end_to_end_table(e2e: dict):
    """DataFrame, one row per end-to-end method (camera + the lab's detector), then the same
    berries with annotated masks and key-points: detection rate, :data:`TABLE_KEYS`, inputs.

    >>> r = {"pcw@0.05": 1.0, "pcw@0.10": 2.0, "pcw@0.20": 3.0, "mae_g": 4.0, "inputs": ["depth"]}
    >>> end_to_end_table({"methods": ["a"], "a": r, "truth_masks": r, "detection_rate": 80.0}).shape
    (2, 6)
    """
    import pandas as pd

    rows = {f"camera + detector: {m}": {"detection %": e2e["detection_rate"], **{k: e2e[m][k] for k in TABLE_KEYS},
                                        "inputs": ", ".join(e2e[m]["inputs"])} for m in e2e["methods"]}
    t = e2e["truth_masks"]
    rows["same berries, annotated inputs: revolution"] = {"detection %": e2e["detection_rate"],
                                                          **{k: t[k] for k in TABLE_KEYS},
                                                          "inputs": ", ".join(t["inputs"])}
    return pd.DataFrame(rows).T
