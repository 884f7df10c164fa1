"""The detector's targets on the CPU (issue 11 of the lab) and the table that checks them.

params.yaml ``detection.targets`` (:class:`TargetsConfig`) are the figures the ``cpu`` profile aims at on the 2-core lab machine;
:func:`target_table` sets every model's measured value beside its target, with the margin, so a
missed target is reported with by how much.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..io import get_path as _get
from ..params import MISSING

__all__ = ["Target", "TargetsConfig", "target_table"]

_OPS = (">=", "<=")


@dataclass
class Target:
    """One target: a metric path in a model's metrics file, ``>=`` or ``<=``, the value."""

    metric: str = MISSING
    op: str = MISSING
    target: float = MISSING

    def __post_init__(self):
        if self.op not in _OPS:
            raise ValueError(f"targets: op of {self.metric!r} must be one of {_OPS}, got {self.op!r}")


@dataclass
class TargetsConfig:
    """params.yaml ``detection.targets``: what the ``cpu`` profile aims at (issue 11)."""

    model: str = MISSING                   # <backbone>_<dataset> the per-metric targets apply to
    metrics: list[Target] = MISSING        # that model's targets, on the whole test split
    all_models_box_map50: float = MISSING  # every model: box mAP@0.5 at least this
    train_total_s: float = MISSING         # all trainings + evaluations within this many seconds


def target_table(metrics: list[dict], targets: TargetsConfig):
    """DataFrame (model, metric, target, measured, margin, met): ``targets.metrics`` for
    ``targets.model``, the box mAP@0.5 floor for every model, the total training time. ``margin`` is
    measured - target (>= targets) or target - measured (<= targets): negative = missed by that much.

    >>> m = {"backbone": "X101", "dataset": "dataset2", "box_map50": 40.0, "benchmark": {"train_wall_s": 60.0}}
    >>> targets = TargetsConfig(model="R50-FPN_dataset1", metrics=[Target("box_map50", ">=", 90.0)],
    ...                         all_models_box_map50=50.0, train_total_s=1800.0)
    >>> t = target_table([m], targets)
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
        if name == targets.model:
            for t in targets.metrics:
                row(name, t.metric, t.op, t.target, _get(x, t.metric))
        if name != targets.model or all(t.metric != "box_map50" for t in targets.metrics):
            row(name, "box_map50", ">=", targets.all_models_box_map50, _get(x, "box_map50"))
    total = sum(_get(x, "benchmark.train_wall_s") or 0.0 for x in metrics)
    row("all models", "train_wall_s (sum)", "<=", targets.train_total_s, float(total))
    return pd.DataFrame(rows)
