"""The localization notebook's remaining work: the camera it renders with, its settings and
finding tables, the off-plane differences and the stage's closing checks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from ..camera import stereo_depth_sd
from .config import METHODS, LocalizationConfig
from .detector import SEGM_IOU_THRESHOLDS
from .simulation import Cameras
from .tables import SWEEP_VARIABLES, sweep_wide

__all__ = ["camera_truth", "intrinsics_table", "depth_sd_at", "settings_table", "implied_table", "crossover_table",
           "off_plane_differences", "check_stage", "mask_iou_shares", "mask_quality_table"]

#: the keys of :func:`lab.localization.implied_noise` the finding table shows
IMPLIED_KEYS = ("target_mm", "mean_px", "std_px", "rms_px_mean", "n_bracketed", "n_seeds")


def camera_truth(params: LocalizationConfig):
    """The camera the scene is rendered with: ``camera_truth`` of the section, or (None) the
    published camera that ``calibration.truth`` of params.yaml names (:mod:`lab.papers`)."""
    if params.camera_truth is not None:
        return params.camera_truth
    from ..config import load_params
    from ..papers import camera_params

    return camera_params(load_params("calibration")["truth"])


def intrinsics_table(cams: Cameras) -> pd.DataFrame:
    """fx, fy, cx, cy of the rendering camera and of the one the plane hypothesis uses."""
    return pd.DataFrame({"truth (rendering)": cams.plane_truth.K.ravel()[[0, 4, 2, 5]],
                         "used by the plane hypothesis": cams.plane_est.K.ravel()[[0, 4, 2, 5]]},
                        index=["fx", "fy", "cx", "cy"])


def depth_sd_at(params: LocalizationConfig, cams: Cameras) -> dict:
    """``{"depth_sd_at_<z>_mm": sd}``: the D400 depth error (:func:`lab.camera.stereo_depth_sd`)
    at each working distance of ``distance_mm``, with the depth focal ``depth.focal_px`` (None:
    the RGB-D camera's fx)."""
    d = params.depth
    return {f"depth_sd_at_{z:g}_mm": float(stereo_depth_sd(float(z), focal_px=d.focal_px or cams.rgbd.fx,
                                                           baseline=d.baseline_mm, subpixel=d.subpixel))
            for z in params.distance_mm}


def settings_table(params: LocalizationConfig, cams: Cameras, results: dict) -> pd.DataFrame:
    """One column ``setting``: the error sources switched on, the pixel noise used and where
    each came from, and the depth error at each working distance (:func:`depth_sd_at`)."""
    noise = results["noise"]
    return pd.Series({**dataclasses.asdict(params.errors), **noise["used"],
                      **{f"{k} from": v for k, v in noise["source"].items()},
                      **depth_sd_at(params, cams)}).to_frame("setting")


def implied_table(implied: dict) -> pd.DataFrame:
    """The finding: the box-centre noise P2's mean implies (:func:`lab.localization.implied_noise`)."""
    return pd.Series({k: implied[k] for k in IMPLIED_KEYS},
                     name=f"P2's {implied['target_mm']} mm is consistent with this box-centre error "
                          f"(sd per axis, px of P2's camera)").to_frame()


def crossover_table(figures: dict) -> pd.DataFrame:
    """The off-plane deviations where RGB-D starts to win, from :func:`stage_metrics`' dict."""
    return pd.DataFrame(figures["crossover_off_plane_mm"], index=["off-plane deviation (mm) where RGB-D starts to win"]).T


def off_plane_differences(sw: pd.DataFrame) -> pd.DataFrame:
    """The off-plane sweep, one column per method indexed by the deviation, plus the plane
    hypothesis' mean error minus the RGB-D one's: box centre (a) - mask median (c), picking
    point (b) - picking point (d), mm."""
    off = sweep_wide(sw).set_index("off_plane_mm")
    off["plane (a) - rgbd (c), mm"] = off["plane_box_centre"] - off["rgbd_mask_median"]
    off["plane (b) - rgbd (d), mm"] = off["plane_picking_point"] - off["rgbd_picking_point"]
    return off


def check_stage(results: dict, params: LocalizationConfig, plot_paths: list) -> None:
    """The stage's closing checks on what it produced; AssertionError saying which otherwise.

    Table 2 has one row per method; both tables are finite, count ``n_targets`` per method
    and hold min <= mean <= max; with every error source off the plane hypothesis is exact;
    each sweep's CSV has one row per swept value; the metrics JSON (read back from
    ``params.metrics``) holds the on-plane mean, every method's noise sweep and the detector
    it came from; more detection error gives more localization error; the implied noise lies
    in the swept range; the lab detector's Table 2 row is finite.
    """
    from ..io import read_json

    tab = results["table"]
    if list(tab.index) != list(METHODS):
        raise AssertionError(f"table rows {list(tab.index)} are not the methods {list(METHODS)}")
    for t in (results["table"], results["table_off_plane"]):
        if not np.isfinite(t[["mean_mm", "std_mm", "max_mm", "min_mm"]].to_numpy(float)).all():
            raise AssertionError("a table holds a non-finite error")
        if not (t["n"] == params.n_targets).all():
            raise AssertionError(f"a table counts other than {params.n_targets} targets per method")
        if not ((t["min_mm"] <= t["mean_mm"]).all() and (t["mean_mm"] <= t["max_mm"]).all()):
            raise AssertionError("a table's min <= mean <= max does not hold")
    if not any(dataclasses.asdict(params.errors).values()) and not tab.loc["plane_box_centre", "max_mm"] < 1e-6:
        raise AssertionError("exact inputs, yet the plane hypothesis is not exact")  # exact inputs, exact answer
    for var, path in zip(SWEEP_VARIABLES, plot_paths):
        if len(pd.read_csv(path)) != len(getattr(params.sweep, var)):
            raise AssertionError(f"{path}: not one row per value of sweep.{var}")
    saved = read_json(params.metrics)
    if saved["on_plane"]["plane_box_centre"]["mean_mm"] != tab.loc["plane_box_centre", "mean_mm"]:
        raise AssertionError(f"{params.metrics}: on_plane mean differs from the table's")
    if set(saved["noise_sweep"]) != set(METHODS) or saved["lab_detector"]["source"] != params.detector_metrics:
        raise AssertionError(f"{params.metrics}: noise_sweep methods or lab_detector source wrong")
    curve, imp = results["noise_curve"], results["implied"]
    a = curve[curve.method == "plane_box_centre"]
    if not a["mean_mm"].iloc[-1] > a["mean_mm"].iloc[0]:
        raise AssertionError("more detection error did not give more localization error")
    noise_px = params.noise_sweep.noise_px
    if not (imp["mean_px"] is None or min(noise_px) <= imp["mean_px"] <= max(noise_px)):
        raise AssertionError(f"implied noise {imp['mean_px']} px outside the swept {min(noise_px)}..{max(noise_px)}")
    if not np.isfinite(saved["lab_detector"]["table2_row"]["mean_mm"]):
        raise AssertionError(f"{params.metrics}: the lab detector's Table 2 mean is not finite")
    if "rgbd_inputs" in saved:   # issue 24: both inputs on the same targets, the stem offset's source named
        rgbd = saved["rgbd_inputs"]
        if {k.split(".")[0] for k in rgbd["comparison"]} != {"annotated", "camera"}:
            raise AssertionError(f"{params.metrics}: rgbd_inputs.comparison lacks the annotated or camera run")
        if not all(np.isfinite(v["mean_mm"]) for v in rgbd["comparison"].values()):
            raise AssertionError(f"{params.metrics}: an rgbd_inputs.comparison mean is not finite")
        if not rgbd["stem_offset"].get("source"):
            raise AssertionError(f"{params.metrics}: rgbd_inputs.stem_offset names no source")


def mask_iou_shares(targets: pd.DataFrame) -> dict:
    """``{"0.5": share, ...}``: the share of targets whose (c) mask has an IoU of at least each
    :data:`SEGM_IOU_THRESHOLDS` with the ray-cast silhouette (``mask_iou`` of :func:`simulate`)."""
    iou = targets.loc[targets.method == "rgbd_mask_median", "mask_iou"].to_numpy(dtype=float)
    return {f"{t:g}": float(np.mean(iou >= t)) for t in SEGM_IOU_THRESHOLDS}


def mask_quality_table(targets: pd.DataFrame, segm: dict) -> pd.DataFrame:
    """The simulated detector masks beside the detector's own: per IoU threshold, the share of
    simulated (c) masks at least that good (%) and the detection stage's segm AP per class
    (:func:`read_detector_segm`, %). AP is not a share of berries (it averages precision over
    recall), so the columns agree in size, not exactly."""
    shares = mask_iou_shares(targets)
    rows = {f"IoU >= {t:g}": {"simulated masks, % at least": 100.0 * shares[f"{t:g}"],
                             **{f"detector segm AP, {c}": ap[t] for c, ap in segm.items()}}
            for t in SEGM_IOU_THRESHOLDS}
    return pd.DataFrame(rows).T.round(1)
