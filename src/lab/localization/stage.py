"""The localization stage: its runs, its metrics JSON and its ``dvc plots`` curves."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from .config import P2_TABLE2, P2_TABLE4, LocalizationConfig
from .detector import detector_angles, detector_noise_px, focal_length_px
from .noise import implied_noise, noise_curve, noise_sweep, pooled_table
from .report import mask_iou_shares
from .simulation import Cameras, picking_rule, resolve_stem_offset, simulate
from .tables import SWEEP_VARIABLES, crossover, error_table, sweep, sweep_wide

__all__ = ["TABLE2_METHOD", "TABLE2_COLUMNS", "RGBD_METHODS", "RGBD_TABLE_STATS", "rgbd_inputs_table", "resolve_noise", "run_stage", "table2", "with_p2", "table4_with_p2",
           "stage_metrics", "write_plots"]

#: the method of P2's Table 2: its plane hypothesis at the detected box centre
TABLE2_METHOD = "plane_box_centre"
TABLE2_COLUMNS = ("pixel_noise_px", "mean_mm", "std_mm", "max_mm", "min_mm", "n", "success_rate")


def resolve_noise(params: LocalizationConfig, detector_errors: dict, *, focal_px: float) -> dict:
    """The pixel noise the stage runs with: the detector's measured error (group
    ``detector_group``, statistic ``detector_statistic``) on the camera of focal ``focal_px``,
    unless ``pixel_noise_px`` / ``picking_point_noise_px`` override it. A detector that matched no
    berry is an error, unless both are overridden (they then stand in for the measured row too).

    detector_errors : :func:`lab.localization.read_detector_errors`. Returns
    {"measured": the detector's {pixel_noise_px, picking_point_noise_px}, "used": the same
    keys as run, "source": {key: the metrics file or "params override"}}.
    """
    overrides = {k: getattr(params, k) for k in ("pixel_noise_px", "picking_point_noise_px")}
    try:
        measured = detector_noise_px(detector_errors, group=params.detector_group, to_focal_px=focal_px,
                                     statistic=params.detector_statistic)
    except ValueError:
        # a detector that matched no berry (an untrained test-profile model) has no error to
        # measure: only an explicit override of both noises can stand in for it
        if any(v is None for v in overrides.values()):
            raise
        measured = {k: float(v) for k, v in overrides.items()}
    used, source = {}, {}
    for key in ("pixel_noise_px", "picking_point_noise_px"):
        override = getattr(params, key)
        used[key] = measured[key] if override is None else float(override)
        source[key] = detector_errors["path"] if override is None else "params override"
    return {"measured": measured, "used": used, "source": source}


def run_stage(params: LocalizationConfig, cameras: Cameras, *, detector_errors: dict, progress: bool = True) -> dict:
    """Everything the stage reports, seeded by ``params.seed``.

    Returns {"noise": :func:`resolve_noise`, "stem_offset": :func:`resolve_stem_offset`,
    "params": the params run (noise and stem offset resolved),
    "targets": per-target rows of the P2 scenario (``errors`` as in params),
    "targets_off_plane": the same setting with berries off the plane, "table" /
    "table_off_plane": their error tables, "rgbd_inputs_tables": {"camera" / "annotated":
    {"on_plane", "off_plane": error tables of the same targets}} (:func:`rgbd_inputs_table`), "sweeps": {variable: sweep frame},
    "noise_sweep" / "noise_curve": Table 2 against the pixel noise (per seed set / averaged),
    "implied": the noise P2's mean implies (:func:`implied_noise`), "implied_table" /
    "detector_table": pooled tables at the implied noise and at the detector's measured
    noise, "detector_angles": the detector's error per group}.
    """
    seed = int(params.seed)
    tol = params.tolerance_mm
    focal = focal_length_px(cameras.plane_truth)
    noise = resolve_noise(params, detector_errors, focal_px=focal)
    stem = resolve_stem_offset(params)
    params = dataclasses.replace(params, stem_offset_mm=stem["stem_offset_mm"])
    p = dataclasses.replace(params, **noise["used"])
    p_off = dataclasses.replace(p, errors=dataclasses.replace(p.errors, off_plane=True))
    out = {"noise": noise, "stem_offset": stem, "params": p, "targets": simulate(p, cameras, seed=[seed, 0, 0])}
    out["targets_off_plane"] = simulate(p_off, cameras, seed=[seed, 0, 1])
    out["table"] = error_table(out["targets"], tolerance_mm=tol)
    out["table_off_plane"] = error_table(out["targets_off_plane"], tolerance_mm=tol)
    # the same targets with the other RGB-D inputs (camera <-> annotated): what issue 24 changed
    other = {"camera": "annotated", "annotated": "camera"}[p.rgbd_inputs]
    out["rgbd_inputs_tables"] = {
        p.rgbd_inputs: {"on_plane": out["table"], "off_plane": out["table_off_plane"]},
        other: {"on_plane": error_table(simulate(dataclasses.replace(p, rgbd_inputs=other), cameras, seed=[seed, 0, 0]),
                                        tolerance_mm=tol),
                "off_plane": error_table(simulate(dataclasses.replace(p_off, rgbd_inputs=other), cameras,
                                                  seed=[seed, 0, 1]), tolerance_mm=tol)},
    }
    sw = params.sweep
    out["sweeps"] = {
        v: sweep(p, cameras, v, getattr(sw, v), seed=seed, repeats=sw.repeats, progress=progress)
        for v in SWEEP_VARIABLES
    }
    ns = params.noise_sweep
    out["noise_sweep"] = noise_sweep(params, cameras, noise_px=ns.noise_px, n_seeds=ns.n_seeds, progress=progress)
    out["noise_curve"] = noise_curve(out["noise_sweep"])
    out["implied"] = implied_noise(out["noise_sweep"], method=TABLE2_METHOD, target_mm=P2_TABLE2["mean_mm"])
    px = out["implied"]["mean_px"]
    out["implied_table"] = None if px is None else pooled_table(
        params, cameras, pixel_noise_px=px, picking_point_noise_px=px, n_seeds=ns.n_seeds)
    out["detector_table"] = pooled_table(params, cameras, n_seeds=ns.n_seeds, **noise["measured"])
    out["detector_angles"] = detector_angles(detector_errors, to_focal_px=focal, statistic=params.detector_statistic)
    return out


#: the methods whose inputs ``rgbd_inputs`` switches, and the figures the comparison keeps
RGBD_METHODS = ("rgbd_mask_median", "rgbd_picking_point")
RGBD_TABLE_STATS = ("mean_mm", "median_mm", "max_mm", "success_rate")


def rgbd_inputs_table(results: dict) -> pd.DataFrame:
    """What issue 24 changed: methods (c), (d) on the stage's targets (on and off the plane)
    with ``annotated`` inputs (the ray-cast mask, the true stem radius: the stage before) and
    with ``camera`` inputs (a detector's mask, the measured stem offset, the depth checked
    against the berry). Index (scenario, method, inputs), columns: the :data:`RGBD_TABLE_STATS`."""
    rows = []
    for inputs in ("annotated", "camera"):
        for scenario, table in results["rgbd_inputs_tables"][inputs].items():
            for m in RGBD_METHODS:
                rows.append({"inputs": inputs, "scenario": scenario, "method": m,
                             **{c: float(table.loc[m, c]) for c in RGBD_TABLE_STATS}})
    return pd.DataFrame(rows).set_index(["scenario", "method", "inputs"]).sort_index()


def _row(table: pd.DataFrame | None, noise_px: float | None) -> dict:
    if table is None:
        return {c: None for c in TABLE2_COLUMNS}
    r = table.loc[TABLE2_METHOD]
    return {"pixel_noise_px": noise_px, **{c: float(r[c]) for c in TABLE2_COLUMNS[1:]}}


def _table2_rows(results: dict) -> dict:
    p2 = {"pixel_noise_px": None, **{c: P2_TABLE2[c] for c in ("mean_mm", "std_mm", "max_mm", "min_mm", "n")},
          "success_rate": P2_TABLE4["success_rate"]}
    return {"p2": p2, "implied_noise": _row(results["implied_table"], results["implied"]["mean_px"]),
            "lab_detector": _row(results["detector_table"], results["noise"]["measured"]["pixel_noise_px"])}


def table2(results: dict) -> pd.DataFrame:
    """P2's Table 2 layout, method (a): P2's row (success from its Table 4), the row at the
    noise P2's mean implies and the row at the lab detector's measured noise (both pooled
    over the noise sweep's target sets). Index: ``p2``, ``implied_noise``, ``lab_detector``."""
    return pd.DataFrame(_table2_rows(results)).T[list(TABLE2_COLUMNS)].astype(float)


def with_p2(table: pd.DataFrame) -> pd.DataFrame:
    """An :func:`error_table` (Table 2 columns) under P2's row (``P2 (paper)``; its success
    from the arm run, Table 4), rounded to 0.01."""
    cols = ["mean_mm", "std_mm", "max_mm", "min_mm", "n_success", "n", "success_rate"]
    p2 = pd.DataFrame([{**P2_TABLE2, "n_success": P2_TABLE4["n_success"], "success_rate": P2_TABLE4["success_rate"]}],
                      index=["P2 (paper)"])
    return pd.concat([p2, table[cols].astype(float)])[cols].round(2)


def table4_with_p2(table: pd.DataFrame) -> pd.DataFrame:
    """The arm columns of an :func:`error_table` as Table 4 (mean, max, successes) under P2's row."""
    t4 = table[["arm_mean_mm", "arm_max_mm", "arm_n_success", "arm_success_rate"]].astype(float)
    t4.columns = ["mean_mm", "max_mm", "n_success", "success_rate"]
    return pd.concat([pd.DataFrame([{k: P2_TABLE4[k] for k in t4.columns}], index=["P2 (paper)"]), t4]).round(2)


def stage_metrics(results: dict, params: LocalizationConfig) -> dict:
    """Plain-number metrics: every Table 2 / Table 4 figure per method and scenario, P2's
    numbers, the noise sweep, the noise P2 implies, the lab detector's row and where its
    noise came from, the off-plane deviation where RGB-D (c) starts to beat the plane (a)."""
    off = results["sweeps"]["off_plane_mm"]
    pos = off[off.value >= 0]
    noise = results["noise"]
    curve = results["noise_curve"]
    t2 = _table2_rows(results)
    metrics = {
        "p2_table2": P2_TABLE2,
        "p2_table4": P2_TABLE4,
        "on_plane": results["table"].to_dict(orient="index"),
        "off_plane": results["table_off_plane"].to_dict(orient="index"),
        "noise": {
            **{k: (v if params.errors.pixel_noise else 0.0) for k, v in noise["used"].items()},
            "source": noise["source"],
            "errors": dataclasses.asdict(params.errors),
            "tolerance_mm": params.tolerance_mm,
        },
        "noise_sweep": {
            m: {f"{v:g}": {c: g.loc[g.noise_px == v, c].item() for c in ("mean_mm", "std_mm", "max_mm", "min_mm",
                                                                          "success_rate", "mean_mm_sd")}
                for v in g["noise_px"]}
            for m, g in curve.groupby("method", sort=False)
        },
        "implied_pixel_noise_px": results["implied"],
        "lab_detector": {
            "source": params.detector_metrics,
            "group": params.detector_group,
            "statistic": params.detector_statistic,
            **noise["measured"],
            "per_group": {g: {k: None if pd.isna(v) else float(v) for k, v in row.items()}
                          for g, row in results["detector_angles"].to_dict(orient="index").items()},
            "table2_row": t2["lab_detector"],
        },
        "table2": t2,
        "rgbd_inputs": {
            "used": params.rgbd_inputs,
            "stem_offset": results["stem_offset"],
            "mask_head_resolution": params.mask_head_resolution,
            "picking_rule": {"function": "lab.picking.picking_point_3d", "values": "params.yaml detection.picking",
                             **{k: list(v) if isinstance(v, tuple) else v for k, v in picking_rule().items()}},
            "mask_iou_share": mask_iou_shares(results["targets"]),
            "comparison": {f"{r.inputs}.{r.scenario}.{r.method}": {c: float(getattr(r, c)) for c in RGBD_TABLE_STATS}
                           for r in rgbd_inputs_table(results).reset_index().itertuples()},
        },
        "crossover_off_plane_mm": {
            "rgbd_mask_median_beats_plane_box_centre": crossover(pos, worse="plane_box_centre", better="rgbd_mask_median"),
            "rgbd_picking_point_beats_plane_picking_point": crossover(
                pos, worse="plane_picking_point", better="rgbd_picking_point"
            ),
        },
        "sweeps": {
            v: {m: dict(zip(g["value"].tolist(), g["mean_mm"].tolist())) for m, g in sw.groupby("method", sort=False)}
            for v, sw in results["sweeps"].items()
        },
    }
    metrics["on_plane_vs_p2"] = {
        "plane_box_centre_mean_minus_p2_mm": metrics["on_plane"]["plane_box_centre"]["mean_mm"] - P2_TABLE2["mean_mm"]
    }
    return metrics


def write_plots(results: dict, plots_dir) -> list:
    """One CSV per sweep, ``<plots_dir>/vs_<variable>.csv`` (the variable, then one
    mean-error column (mm) per method), and ``vs_noise_px.csv`` (the noise sweep averaged
    over seed sets). Returns the paths."""
    from ..io import atomic_path

    frames = {f"vs_{v}": sweep_wide(sw) for v, sw in results["sweeps"].items()}
    if "noise_curve" in results:
        curve = results["noise_curve"].rename(columns={"noise_px": "value"}).assign(variable="noise_px")
        frames["vs_noise_px"] = sweep_wide(curve)
    paths = []
    for name, frame in frames.items():
        path = Path(plots_dir) / f"{name}.csv"
        with atomic_path(path) as tmp:
            frame.to_csv(tmp, index=False, float_format="%.4f")
        paths.append(path)
    return paths
