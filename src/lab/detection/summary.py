"""The summary across models (stage ``detection_summary``, ``notebooks/03_detectron2_backbones.ipynb``): every
declared model's metrics (:func:`collect_models`), ``03_detectron2_backbones.json`` (:func:`summary_metrics`),
Table III at equal training time (:func:`budget_table`, :func:`plot_learning_curves`: AP against training
minutes beside P1's figures) and the tables the notebooks show."""

from __future__ import annotations

from pathlib import Path

from ..io import get_path, read_json
from .config import DetectionConfig

__all__ = ["collect_models", "time_to_box", "learning_curve_table", "budget_table", "plot_learning_curves", "summary_metrics", "summary_table", "table3_pivot", "paper_table3", "coco_table", "p2_table", "picking_table", "benchmark_table"]

def collect_models(cfg: DetectionConfig) -> list[dict]:
    """The metrics of every model the detection stages train (``detection.models`` and ``detection.chain``:
    ``03_detectron2_<name>.json``), in that order; the real-picture models of stage 06 are its own.
    A missing file is a FileNotFoundError naming it."""
    out = []
    for name in [*cfg.models, *cfg.chain]:
        p = Path(cfg.metrics_dir) / f"03_detectron2_{name}.json"
        if not p.is_file():
            raise FileNotFoundError(f"{p}: the metrics of detection model {name} are missing (run its stage: "
                                    f"dvc repro detection{'_chain' if name in cfg.chain else ''}@{name})")
        m = read_json(p)
        if not m.get("skipped"):
            out.append(m)
    return out


def time_to_box(curve: list[dict], *, box: float = 50.0, key: str = "bbox/AP50") -> float | None:
    """Training seconds at which a learning curve (rows with ``train_s`` and ``key``) first reaches ``box``,
    linearly interpolated between its points (from 0 s at AP 0); None when it never does.

    >>> time_to_box([{"train_s": 100.0, "bbox/AP50": 40.0}, {"train_s": 200.0, "bbox/AP50": 60.0}])
    150.0
    >>> time_to_box([{"train_s": 100.0, "bbox/AP50": 40.0}]) is None
    True
    """
    t0, a0 = 0.0, 0.0
    for row in sorted(curve, key=lambda r: r["train_s"]):
        t1, a1 = float(row["train_s"]), row.get(key)
        if a1 is None:
            continue
        if a1 >= box:
            return t1 if a1 == a0 else t0 + (box - a0) * (t1 - t0) / (a1 - a0)
        t0, a0 = t1, float(a1)
    return None


def learning_curve_table(models: list[dict]):
    """Every model's val learning curve (pandas DataFrame): rows (model, iteration) with the training
    minutes and the val box / mask / key-point AP50 (%)."""
    import pandas as pd

    rows = [{"model": f'{x["backbone"]}_{x["dataset"]}', "iteration": r["iteration"],
             "train min": r.get("train_s", float("nan")) / 60.0,
             **{k: r.get(k) for k in ("bbox/AP50", "segm/AP50", "keypoints/AP50")}}
            for x in models for r in x.get("learning_curve") or []]
    cols = ["model", "iteration", "train min", "bbox/AP50", "segm/AP50", "keypoints/AP50"]
    return pd.DataFrame(rows, columns=cols).set_index(["model", "iteration"])


def budget_table(models: list[dict], *, box: float = 50.0, untrained: tuple[str, ...] = ()):
    """Table III's comparison at equal training time (pandas DataFrame, one row per model): its start, the
    training budget (min), the iterations it trained and the one kept, the measured step (s), when its val box AP50
    first reached ``box`` (min; :func:`time_to_box`, None: not within its budget), its last val box AP50 and the
    test box mAP@0.5. ``untrained``: P1 backbones the profile leaves out, each a row that says so."""
    import pandas as pd

    rows = []
    for x in models:
        sch, c = x.get("schedule") or {}, x.get("learning_curve") or []
        t = time_to_box(c, box=box) if c else None
        rows.append({"model": f'{x["backbone"]}_{x["dataset"]}', "start": x.get("init"),
                     "budget min": None if sch.get("budget_s") is None else sch["budget_s"] / 60.0,
                     "iterations": x.get("max_iter"), "kept iteration": sch.get("best_iteration"),
                     "step s": x["benchmark"].get("train_s_per_iter"),
                     f"min to val box {box:.0f}": None if t is None else t / 60.0,
                     "last val box AP50": c[-1].get("bbox/AP50") if c else None, "test box mAP@0.5": x.get("box_map50"),
                     "from scratch, same budget": ((x.get("link") or {}).get("box_map50") or {}).get("scratch"),
                     "note": "" if t is not None or not c else f"below {box:.0f} within its budget"})
    for name in untrained:
        rows.append({"model": name, "note": "not trained by this profile (paper profile: P1's schedule on a GPU)"})
    return pd.DataFrame(rows).set_index("model")


def plot_learning_curves(axes, models: list[dict], *, box: float = 50.0) -> None:
    """Val AP50 against training minutes on this machine, one line per model, on three axes (box, mask,
    key-points); P1's published AP50 of each backbone on that data set (pluckable, :func:`lab.papers.table3_rows`)
    as a dashed line in its colour where P1 has one; the box panel marks ``box`` and when each model passed it."""
    from ..papers import table3_rows

    for ax, key, task in zip(axes, ("bbox/AP50", "segm/AP50", "keypoints/AP50"), (None, "segm", "kp")):
        for x in models:
            c = [r for r in x.get("learning_curve") or [] if r.get(key) is not None]
            name = f'{x["backbone"]} {x["dataset"]}'
            (line,) = ax.plot([0.0] + [r["train_s"] / 60 for r in c], [0.0] + [r[key] for r in c], marker="o", label=name)
            if task:
                pub = [r["AP50"] for r in table3_rows(x["dataset"]) if r["backbone"] == x["backbone"]
                       and r["task"] == task and r["class"] == "pluckable"]
                if pub:
                    ax.axhline(pub[0], ls="--", lw=1, color=line.get_color(), label=f"P1 {name}: {pub[0]:.1f}")
            elif (t := time_to_box(c, box=box, key=key)) is not None:
                ax.plot([t / 60], [box], marker="*", ms=12, color=line.get_color())
        if task is None:
            ax.axhline(box, ls=":", color="grey", label=f"box AP50 {box:.0f}")
        ax.set(title=f"val {key}", xlabel="training minutes (this machine)", ylim=(0, 100))
    axes[0].set_ylabel("AP50 (%)")
    for ax in axes:
        ax.legend(fontsize=6)


def summary_metrics(models: list[dict], *, serve: dict | None = None) -> dict:
    """The content of ``03_detectron2_backbones.json``: per ``<backbone>_<dataset>`` the profile,
    Table III, box mAP@0.5, pluckable key-point AP50 (P1's averaged OKS and COCO's sigmas), P2's
    precision / recall, the median picking-point error (px) and the benchmark; ``train_total_s``
    (every model's training + evaluation wall time); ``serve_benchmark`` (:func:`serve_summary`) when given.

    >>> m = {"backbone": "X101", "dataset": "dataset1", "profile": "cpu",
    ...      "p2": {"all": {"map50": 1.0, "pluckable_precision": 0.5, "pluckable_recall": 0.25}},
    ...      "picking": {"pluckable": {"pick_err_px_median": 4.0}},
    ...      "table3": {"keypoints": {"pluckable": {"AP50": 2.0}}}, "benchmark": {"train_wall_s": 3.0}}
    >>> s = summary_metrics([m])
    >>> s["models"]["X101_dataset1"]["pluckable_kpt_AP50"], s["models"]["X101_dataset1"]["p2"], s["train_total_s"]
    (2.0, {'precision': 0.5, 'recall': 0.25}, 3.0)
    """
    return {"models": {f'{x["backbone"]}_{x["dataset"]}': {
        "profile": x["profile"], "table3": x["table3"], "map50": x["p2"]["all"]["map50"],
        "box_map50": x["p2"]["all"]["map50"],
        "pluckable_kpt_AP50": x["table3"]["keypoints"]["pluckable"]["AP50"],
        "coco_sigmas": {"keypoints": {"pluckable": {"AP50": get_path(x, "coco_sigmas.keypoints.pluckable.AP50")}}},
        "p2": {"precision": x["p2"]["all"]["pluckable_precision"], "recall": x["p2"]["all"]["pluckable_recall"]},
        "picking": {"median_px": x["picking"]["pluckable"]["pick_err_px_median"]},
        "benchmark": {k: v for k, v in x["benchmark"].items() if k != "components"},
        "schedule": x.get("schedule"),
        "budget_s": (x.get("schedule") or {}).get("budget_s"),
        "init": x.get("init"),
        "learning_curve": x.get("learning_curve"),
        "time_to_box50_s": time_to_box(x.get("learning_curve") or []) if x.get("learning_curve") else None,
        "p2_operating": x.get("p2_operating"),
        **({"link": x["link"]} if "link" in x else {}),
    } for x in models}, "train_total_s": float(sum(x["benchmark"]["train_wall_s"] for x in models)),
        **({"serve_benchmark": serve} if serve is not None else {})}


def summary_table(metrics: list[dict]):
    """Table III across models (pandas DataFrame): one row per (backbone, data set, task, class)
    with AP50 / AP70 / AP90 (%)."""
    import pandas as pd

    rows = []
    for m in metrics:
        for task, per in m["table3"].items():
            for cls, aps in per.items():
                rows.append({"dataset": m["dataset"], "backbone": m["backbone"], "task": task, "class": cls, **aps})
    return pd.DataFrame(rows)


def table3_pivot(metrics: list[dict]):
    """Table III in P1's layout: rows (dataset, backbone), columns (task, class, AP@)."""
    t3 = summary_table(metrics)
    table = t3.pivot_table(index=["dataset", "backbone"], columns=["task", "class"], values=["AP50", "AP70", "AP90"])
    return table.reorder_levels([1, 2, 0], axis=1).sort_index(axis=1)


def paper_table3(metrics: list[dict]):
    """P1's published Table III (:data:`lab.papers.P1_TABLE3`) beside the lab's, per (dataset, backbone,
    task, class): columns ``lab AP50`` ... and ``P1 AP50`` ... (NaN where P1 has no such row)."""
    import pandas as pd

    from ..papers import table3_rows

    lab = summary_table(metrics)
    if lab.empty:
        return lab
    lab = lab.assign(task=lab["task"].replace({"keypoints": "kp"}))
    p1 = pd.DataFrame([{"dataset": ds, **r} for ds in sorted(set(lab["dataset"])) for r in table3_rows(ds)])
    keys = ["dataset", "backbone", "task", "class"]
    aps = ["AP50", "AP70", "AP90"]
    out = lab.set_index(keys)[aps].add_prefix("lab ")
    if not p1.empty:
        out = out.join(p1.set_index(keys)[aps].add_prefix("P1 "), how="left")
    return out


def coco_table(metrics: list[dict]):
    """Standard COCO AP / AP50 / AP75 (%) per model and task, rows (dataset, backbone)."""
    import pandas as pd

    return pd.DataFrame([{"dataset": x["dataset"], "backbone": x["backbone"],
                          **{f"{task} {k}": v for task, d in x["coco"].items() for k, v in d.items()}}
                         for x in metrics]).set_index(["dataset", "backbone"])


def p2_table(metrics: list[dict]):
    """P2's detector view per model and illumination (all, normal, low, high)."""
    import pandas as pd

    rows = []
    for x in metrics:
        for light, d in [("all", x["p2"]["all"]), *x["p2"]["illumination"].items()]:
            rows.append({"dataset": x["dataset"], "backbone": x["backbone"], "illumination": light,
                         **{k: d[k] for k in ("n_images", "pluckable_precision", "pluckable_recall", "map50", "map50_95")}})
    return pd.DataFrame(rows).set_index(["dataset", "backbone", "illumination"])


def picking_table(metrics: list[dict]):
    """Picking-point and orientation errors per model and group (all, class, visibility)."""
    import pandas as pd

    rows = [{"dataset": x["dataset"], "backbone": x["backbone"], "group": g, **d}
            for x in metrics for g, d in x["picking"].items()]
    return pd.DataFrame(rows).set_index(["dataset", "backbone", "group"])


def benchmark_table(metrics: list[dict]):
    """Schedule and timings per model (the machine named)."""
    import pandas as pd

    rows = []
    for x in metrics:
        b = x["benchmark"]
        sch = x.get("schedule") or {}
        rows.append({"dataset": x["dataset"], "backbone": x["backbone"], "profile": x["profile"], "init": x.get("init"),
                     "budget s": sch.get("budget_s"), "iterations": x["max_iter"], "kept": sch.get("kept"),
                     "best it": sch.get("best_iteration"), "input px": x["input_min_size_train"][0],
                     "isa": b.get("isa"), "path": b.get("path"), "faster path": b.get("faster_path"),
                     **{f"step s ({k})": v for k, v in b.get("step_s", {}).items()},
                     "speed-up vs baseline": b.get("speedup_vs_fp32"), "bf16 speed-up": b.get("speedup_bf16"),
                     **{k: b[k] for k in ("train_s_per_iter", "train_wall_s", "forward_ms", "exported_ms",
                                          "exported_speedup", "device") if k in b}})
    return pd.DataFrame(rows).set_index(["dataset", "backbone"])
