"""The detector's targets on the CPU (issue 11 of the lab) and the table that checks them.

:data:`CPU_TARGETS` are the figures the ``cpu`` profile aims at on the 2-core lab machine;
:func:`target_table` sets every model's measured value beside its target, with the margin, so a
missed target is reported with by how much.
"""

from __future__ import annotations

from ..io import get_path as _get

__all__ = ["CPU_TARGETS", "ALL_MODELS_BOX_MAP50", "TRAIN_TOTAL_S", "target_table"]

#: (metric path in a model's metrics file, comparison, target) for R50-FPN on Dataset-1, whole test split
CPU_TARGETS: tuple[tuple[str, str, float], ...] = (
    ("table3.keypoints.pluckable.AP50", ">=", 85.0),        # P1's averaged OKS
    ("coco_sigmas.keypoints.pluckable.AP50", ">=", 60.0),   # COCO-style sigmas
    ("table3.segm.pluckable.AP50", ">=", 85.0),
    ("box_map50", ">=", 90.0),
    ("picking.pluckable.pick_err_px_median", "<=", 6.0),
    ("p2.all.pluckable_precision", ">=", 0.8),
    ("p2.all.pluckable_recall", ">=", 0.8),
    ("benchmark.speedup_vs_fp32", ">=", 3.0),
)
#: every one of the six models: box mAP@0.5 at least this
ALL_MODELS_BOX_MAP50 = 50.0
#: all six trainings + evaluations within this many seconds
TRAIN_TOTAL_S = 1800.0


def target_table(metrics: list[dict]):
    """DataFrame (model, metric, target, measured, margin, met): :data:`CPU_TARGETS` for R50-FPN on
    Dataset-1, the box mAP@0.5 floor for every model, the total training time. ``margin`` is
    measured - target (>= targets) or target - measured (<= targets): negative = missed by that much.

    >>> m = {"backbone": "X101", "dataset": "dataset2", "box_map50": 40.0, "benchmark": {"train_wall_s": 60.0}}
    >>> t = target_table([m])
    >>> t[["measured", "margin", "met"]].values.tolist()
    [[40.0, -10.0, False], [60.0, 1740.0, True]]
    """
    import pandas as pd

    rows = []

    def row(model, metric, op, target, value):
        ok = value is not None and (value >= target if op == ">=" else value <= target)
        margin = None if value is None else (value - target if op == ">=" else target - value)
        rows.append({"model": model, "metric": metric, "target": f"{op} {target:g}", "measured": value,
                     "margin": margin, "met": bool(ok)})

    for x in metrics:
        name = f'{x["backbone"]}_{x["dataset"]}'
        if name == "R50-FPN_dataset1":
            for path, op, target in CPU_TARGETS:
                row(name, path, op, target, _get(x, path))
        if name != "R50-FPN_dataset1" or all(p != "box_map50" for p, _, _ in CPU_TARGETS):
            row(name, "box_map50", ">=", ALL_MODELS_BOX_MAP50, _get(x, "box_map50"))
    total = sum(_get(x, "benchmark.train_wall_s") or 0.0 for x in metrics)
    row("all models", "train_wall_s (sum)", "<=", TRAIN_TOTAL_S, float(total))
    return pd.DataFrame(rows)
