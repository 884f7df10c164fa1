"""The detector's targets on the CPU (issue 11 of the lab) and the table that checks them.

params.yaml ``detection.targets`` (:class:`TargetsConfig`) are the figures the ``cpu`` profile aims at on the 2-core lab machine;
:func:`target_table` sets every model's measured value beside its target, with the margin, so a
missed target is reported with by how much.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..io import get_path as _get
from ..params import MISSING

__all__ = ["Target", "RelativeTarget", "TargetsConfig", "target_table"]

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
class RelativeTarget:
    """A model's metric within ``points`` of a reference model's (issue 21: the robot backbone vs R50-FPN)."""

    model: str = MISSING       # <backbone>_<dataset>
    reference: str = MISSING   # <backbone>_<dataset>
    metric: str = MISSING      # a metric path of both metrics files
    points: float = MISSING    # at most this far below the reference


@dataclass
class TargetsConfig:
    """params.yaml ``detection.targets``: what the ``cpu`` profile aims at (issues 11 and 21)."""

    model: str = MISSING                   # <backbone>_<dataset> the per-metric targets apply to
    metrics: list[Target] = MISSING        # that model's targets, on the whole test split
    robot_model: str = MISSING             # the robot's model (<backbone>_<dataset>)
    robot_metrics: list[Target] = MISSING  # its own targets (e.g. exported vs PyTorch forward)
    relative: list[RelativeTarget] = MISSING   # model-vs-reference targets
    serve_total_ms: float = MISSING        # frame -> robot targets with the robot's model, per frame
    all_models_box_map50: float = MISSING  # every model: box mAP@0.5 at least this
    train_total_s: float = MISSING         # all trainings + evaluations within this many seconds


def target_table(metrics: list[dict], targets: TargetsConfig, *, serve: dict | None = None):
    """DataFrame (model, metric, target, measured, margin, met): ``targets.metrics`` for
    ``targets.model``, ``targets.robot_metrics`` for ``targets.robot_model``, each relative target
    (model - reference >= -points), the box mAP@0.5 floor for every model, the total training time and,
    with ``serve`` (:func:`lab.robot.benchmark.serve_summary`), the frame -> robot time. ``margin`` is
    measured - target (>= targets) or target - measured (<= targets): negative = missed by that much.

    >>> m = {"backbone": "X101", "dataset": "dataset2", "box_map50": 40.0, "benchmark": {"train_wall_s": 60.0}}
    >>> r = {"backbone": "R50-FPN", "dataset": "dataset1", "box_map50": 45.0, "benchmark": {"train_wall_s": 0.0}}
    >>> targets = TargetsConfig(model="R50-FPN_dataset1", metrics=[Target("box_map50", ">=", 90.0)],
    ...                         robot_model="X101_dataset2", robot_metrics=[],
    ...                         relative=[RelativeTarget("X101_dataset2", "R50-FPN_dataset1", "box_map50", 3.0)],
    ...                         serve_total_ms=150.0, all_models_box_map50=50.0, train_total_s=1800.0)
    >>> t = target_table([m, r], targets, serve={"total_ms": 120.0})
    >>> t[["metric", "measured", "margin", "met"]].values.tolist()  # doctest: +NORMALIZE_WHITESPACE
    [['box_map50', 40.0, -10.0, False], ['box_map50', 45.0, -45.0, False],
     ['box_map50 - R50-FPN_dataset1', -5.0, -2.0, False], ['train_wall_s (sum)', 60.0, 1740.0, True],
     ['serve total_ms', 120.0, 30.0, True]]
    """
    import pandas as pd

    rows = []

    def row(model, metric, op, target, value):
        ok = value is not None and (value >= target if op == ">=" else value <= target)
        margin = None if value is None else (value - target if op == ">=" else target - value)
        rows.append({"model": model, "metric": metric, "target": f"{op} {target:g}", "measured": value,
                     "margin": margin, "met": bool(ok)})

    by_name = {f'{x["backbone"]}_{x["dataset"]}': x for x in metrics}
    for name, x in by_name.items():
        own = [*(targets.metrics if name == targets.model else []),
               *(targets.robot_metrics if name == targets.robot_model else [])]
        for t in own:
            row(name, t.metric, t.op, t.target, _get(x, t.metric))
        if all(t.metric != "box_map50" for t in own):
            row(name, "box_map50", ">=", targets.all_models_box_map50, _get(x, "box_map50"))
    for t in targets.relative:
        a, b = by_name.get(t.model), by_name.get(t.reference)
        va, vb = (_get(a, t.metric) if a else None), (_get(b, t.metric) if b else None)
        row(t.model, f"{t.metric} - {t.reference}", ">=", -t.points, None if va is None or vb is None else va - vb)
    total = sum(_get(x, "benchmark.train_wall_s") or 0.0 for x in metrics)
    row("all models", "train_wall_s (sum)", "<=", targets.train_total_s, float(total))
    if serve is not None:
        row(serve.get("model", targets.robot_model), "serve total_ms", "<=", targets.serve_total_ms, serve.get("total_ms"))
    return pd.DataFrame(rows)
