"""The detection stage's measured image errors, carried across cameras as angles.

The detection stage (``03_detectron2_<backbone>_<dataset>.json``) reports, per group of
berries (``picking.<group>``), the Euclidean image error of the picking point
(``pick_err_px_<stat>``) and of the box centre (``box_centre_err_px_<stat>``) in pixels of
the camera it evaluated (``camera``: fx, fy, cx, cy, width, height). An error of e px seen
with focal length f is an angle e / f (rad, small angles), so the same detector on P2's
camera (focal f2) errs by e f2 / f px. The localization simulation draws that error as a
2-D isotropic Gaussian with sd s per axis; its Euclidean error is Rayleigh distributed,
so s follows from the reported statistic: rms = s sqrt(2), mean = s sqrt(pi / 2),
median = s sqrt(2 ln 2).

>>> round(convert_pixel_error(14.5, from_focal_px=612.41, to_focal_px=1385.42), 2)   # D435i -> P2
32.8
>>> round(per_axis_sd(10.0, statistic="rms"), 4)
7.0711
"""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from ..io import read_json
from .config import DETECTOR_GROUPS, DETECTOR_STATISTICS

__all__ = ["DETECTED_POINTS", "CAMERA_KEYS", "read_detector_errors", "focal_length_px", "pixel_error_to_angle",
           "convert_pixel_error", "per_axis_sd", "detector_angles", "detector_noise_px", "SEGM_IOU_THRESHOLDS",
           "read_detector_segm"]

#: the two detected points and their key prefix in the detection metrics
DETECTED_POINTS = {"box_centre": "box_centre_err_px", "picking_point": "pick_err_px"}
CAMERA_KEYS = ("fx", "fy", "cx", "cy", "width", "height")
#: Euclidean error statistic / per-axis sd for a 2-D isotropic Gaussian (Rayleigh)
_RAYLEIGH = {"rms": math.sqrt(2.0), "mean": math.sqrt(math.pi / 2.0), "median": math.sqrt(2.0 * math.log(2.0))}


def read_detector_errors(path, *, statistic: str) -> dict:
    """The ``camera`` and ``picking`` blocks of a detection metrics JSON, checked.

    Every group of :data:`DETECTOR_GROUPS` must hold ``n`` and, for each detected point,
    ``<prefix>_<statistic>`` (null allowed when n = 0). Raises ValueError naming the file
    and the missing key. Returns {"path", "camera": {fx, fy, cx, cy, width, height},
    "picking": {group: {"n", "box_centre", "picking_point"}} (px of that camera)}.
    """
    if statistic not in DETECTOR_STATISTICS:
        raise ValueError(f"statistic must be one of {DETECTOR_STATISTICS}, got {statistic!r}")
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: detection metrics not found (run the detection stage: dvc repro detection)")
    data = read_json(path)
    camera = data.get("camera") if isinstance(data, dict) else None
    if not isinstance(camera, dict):
        raise ValueError(f"{path}: no 'camera' block (fx, fy, cx, cy, width, height of the evaluated images); "
                         "re-run the detection stage")
    missing = [k for k in CAMERA_KEYS if not isinstance(camera.get(k), (int, float))]
    if missing:
        raise ValueError(f"{path}: camera lacks {missing}")
    picking = data.get("picking")
    if not isinstance(picking, dict):
        raise ValueError(f"{path}: no 'picking' block")
    out = {}
    for group in DETECTOR_GROUPS:
        g = picking.get(group)
        if not isinstance(g, dict) or "n" not in g:
            raise ValueError(f"{path}: picking.{group}.n is missing")
        row = {"n": int(g["n"])}
        for point, prefix in DETECTED_POINTS.items():
            key = f"{prefix}_{statistic}"
            if key not in g:
                raise ValueError(f"{path}: picking.{group}.{key} is missing (a detection stage older than issue 16?)")
            if g[key] is None and row["n"] > 0:
                raise ValueError(f"{path}: picking.{group}.{key} is null although n = {row['n']}")
            row[point] = None if g[key] is None else float(g[key])
        out[group] = row
    return {"path": str(path), "camera": {k: float(camera[k]) for k in CAMERA_KEYS}, "picking": out}


#: the mask IoU thresholds of the detection stage's Table III segm AP (``table3.segm.<class>.AP50`` ...)
SEGM_IOU_THRESHOLDS = (0.5, 0.7, 0.9)


def read_detector_segm(path) -> dict:
    """The detection stage's mask quality: ``{class: {0.5: AP50, 0.7: AP70, 0.9: AP90}}`` (%, per
    class of ``table3.segm``). Raises ValueError naming the file and the missing key."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: detection metrics not found (run the detection stage: dvc repro detection)")
    data = read_json(path)
    segm = data.get("table3", {}).get("segm") if isinstance(data, dict) else None
    if not isinstance(segm, dict) or not segm:
        raise ValueError(f"{path}: no 'table3.segm' block (the mask AP per class)")
    out = {}
    for cls, row in segm.items():
        keys = [f"AP{round(100 * t)}" for t in SEGM_IOU_THRESHOLDS]
        missing = [k for k in keys if not isinstance(row.get(k), (int, float))]
        if missing:
            raise ValueError(f"{path}: table3.segm.{cls} lacks {missing}")
        out[cls] = {t: float(row[k]) for t, k in zip(SEGM_IOU_THRESHOLDS, keys)}
    return out


def focal_length_px(camera) -> float:
    """One focal length for an isotropic image error: sqrt(fx fy), px.

    camera : a mapping with fx, fy or a :class:`lab.camera.CameraModel`.
    """
    fx, fy = (camera["fx"], camera["fy"]) if isinstance(camera, dict) else (camera.fx, camera.fy)
    return math.sqrt(float(fx) * float(fy))


def pixel_error_to_angle(error_px, *, focal_px: float):
    """An image error (px) as the angle it subtends at the camera centre (rad): e / f."""
    return error_px / float(focal_px)


def convert_pixel_error(error_px, *, from_focal_px: float, to_focal_px: float):
    """The same angular error on another camera: e * f_to / f_from (px of the second camera)."""
    return pixel_error_to_angle(error_px, focal_px=from_focal_px) * float(to_focal_px)


def per_axis_sd(error_px, *, statistic: str):
    """The per-axis sd of a 2-D isotropic Gaussian whose Euclidean error has this statistic."""
    if statistic not in _RAYLEIGH:
        raise ValueError(f"statistic must be one of {tuple(_RAYLEIGH)}, got {statistic!r}")
    return error_px / _RAYLEIGH[statistic]


def detector_angles(errors: dict, *, to_focal_px: float, statistic: str) -> pd.DataFrame:
    """Per group: n, each point's error in px of the detector's camera, in mrad, in px of
    the target camera (Euclidean, the same statistic) and as per-axis sd there.

    errors : :func:`read_detector_errors`. Groups with n = 0 keep NaN.
    """
    f_det = focal_length_px(errors["camera"])
    rows = {}
    for group, g in errors["picking"].items():
        row = {"n": g["n"]}
        for point in DETECTED_POINTS:
            e = float("nan") if g[point] is None else g[point]
            row[f"{point}_px"] = e
            row[f"{point}_mrad"] = 1000.0 * pixel_error_to_angle(e, focal_px=f_det)
            row[f"{point}_px_target"] = convert_pixel_error(e, from_focal_px=f_det, to_focal_px=to_focal_px)
            row[f"{point}_sd_px_target"] = per_axis_sd(row[f"{point}_px_target"], statistic=statistic)
        rows[group] = row
    return pd.DataFrame(rows).T


def detector_noise_px(errors: dict, *, group: str, to_focal_px: float, statistic: str) -> dict:
    """The simulation's pixel noise from the detector's measured error of one group:
    {"pixel_noise_px": box centre, "picking_point_noise_px": picking point} (sd per axis,
    px of the camera of focal ``to_focal_px``). Raises ValueError when the group is empty."""
    g = errors["picking"][group]
    if g["n"] == 0:
        raise ValueError(f"{errors['path']}: picking.{group} has n = 0: no measured error to use")
    f_det = focal_length_px(errors["camera"])
    sd = {point: per_axis_sd(convert_pixel_error(g[point], from_focal_px=f_det, to_focal_px=to_focal_px),
                             statistic=statistic) for point in DETECTED_POINTS}
    return {"pixel_noise_px": float(sd["box_centre"]), "picking_point_noise_px": float(sd["picking_point"])}
