"""The schema of params.yaml ``localization``, the four methods and P2's published figures."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ..camera import LensParams, PinholeParams
from ..papers import P2_TABLE2_LOCALIZATION_MM, P2_TABLE4_ROBOT_MM
from ..params import MISSING

__all__ = ["LocalizationConfig", "ErrorSources", "MountConfig", "BerryConfig", "DepthConfig", "SweepConfig",
           "OffPlaneConfig", "ExtrinsicNoiseConfig",
           "NoiseSweepConfig", "METHODS", "RGBD_INPUTS", "P2_TABLE2", "P2_TABLE4", "DETECTOR_GROUPS", "DETECTOR_STATISTICS"]

METHODS = ("plane_box_centre", "plane_picking_point", "rgbd_mask_median", "rgbd_picking_point")
#: P2's Table 2 (vision only) and Table 4 (the arm at the target), :mod:`lab.papers`, in this stage's names
P2_TABLE2 = {"mean_mm": P2_TABLE2_LOCALIZATION_MM["mean"], "std_mm": P2_TABLE2_LOCALIZATION_MM["std"],
             "max_mm": P2_TABLE2_LOCALIZATION_MM["max"], "min_mm": P2_TABLE2_LOCALIZATION_MM["min"],
             "n": P2_TABLE2_LOCALIZATION_MM["n_points"]}
_SUCCESS, _TRIALS = P2_TABLE4_ROBOT_MM["successful_trials"]
P2_TABLE4 = {"mean_mm": P2_TABLE4_ROBOT_MM["mean_positioning_error"], "max_mm": P2_TABLE4_ROBOT_MM["max_deviation"],
             "n_success": _SUCCESS, "n": _TRIALS, "success_rate": _SUCCESS / _TRIALS}
#: the groups of the detection stage's ``picking`` block (its metrics JSON)
DETECTOR_GROUPS = ("all", "pluckable", "unpluckable", "visible", "occluded")
#: statistics of the Euclidean image error the detection stage reports (``pick_err_px_<stat>``)
DETECTOR_STATISTICS = ("rms", "mean", "median")
#: what the RGB-D methods (c), (d) read: ``camera`` (a detector's mask, a measured stem offset)
#: or ``annotated`` (the ray-cast mask and true stem radius: the stage before issue 24)
RGBD_INPUTS = ("camera", "annotated")


@dataclass
class ErrorSources:
    """params.yaml ``localization.errors``: each error source on or off."""

    pixel_noise: bool = MISSING
    calibration: bool = MISSING
    off_plane: bool = MISSING
    depth_noise: bool = MISSING
    extrinsics: bool = MISSING


@dataclass
class MountConfig:
    """The camera centre in the robot base (mm) and an extra rotation (deg, x then y then z)."""

    translation_mm: list[float] = MISSING
    rotation_deg: list[float] = MISSING


@dataclass
class BerryConfig:
    radius_mm: list[float] = MISSING
    stem_gap_mm: float = MISSING
    stem_above_mm: float = MISSING
    stem_radius_mm: float = MISSING
    background_mm: float = MISSING


@dataclass
class DepthConfig:
    """The D435i reading: ``sigma_z = z^2 s / (f B)`` then quantisation; focal_px None = the colour fx."""

    subpixel: float = MISSING
    baseline_mm: float = MISSING
    quant_mm: float = MISSING
    focal_px: Optional[float] = MISSING


@dataclass
class OffPlaneConfig:
    """``localization.off_plane_mm``: the berry centre off the plane, mm (+ towards the
    camera), a normal distribution (``dist: normal``)."""

    dist: str = MISSING
    mean: float = MISSING
    sd: float = MISSING

    def __post_init__(self):
        if self.dist != "normal":
            raise ValueError(f"off_plane_mm.dist must be 'normal', got {self.dist!r}")


@dataclass
class ExtrinsicNoiseConfig:
    """``localization.extrinsic_noise``: the hand-eye error, sd per axis."""

    translation_mm: float = MISSING
    rotation_deg: float = MISSING


@dataclass
class SweepConfig:
    repeats: int = MISSING
    distance_mm: list[float] = MISSING
    angle_deg: list[float] = MISSING
    off_plane_mm: list[float] = MISSING


@dataclass
class NoiseSweepConfig:
    """Table 2 against the detection error: ``noise_px`` (sd per axis, px of P2's camera, box
    centre and picking point alike), each level on ``n_seeds`` sets of ``n_targets`` targets."""

    noise_px: list[float] = MISSING
    n_seeds: int = MISSING


@dataclass
class LocalizationConfig:
    """params.yaml ``localization``: the schema of the localization stage (values there).

    ``pixel_noise_px`` / ``picking_point_noise_px``: None = the detector's measured error
    (``detector_metrics``, group ``detector_group``, statistic ``detector_statistic``);
    a number overrides it (a what-if study).

    ``rgbd_inputs``: what methods (c), (d) read. ``camera`` (the default): the mask a detector
    gives (:func:`lab.localization.detector_mask`: the silhouette through Mask R-CNN's
    ``mask_head_resolution`` mask, moved by the detector's box-centre error), a stem offset
    measured from the data (``stem_offset_mm``; None = the median peduncle radius of
    Dataset-1, ``synth.berry.peduncle_radius_mm``) and a picking depth checked against the
    berry's (:func:`lab.picking.picking_point_3d`, with ``detection.picking``'s values). ``annotated``: the ray-cast mask and, where the ray
    hit the peduncle, its true radius (the stage before issue 24, kept for comparison).
    """

    seed: int = MISSING
    camera_json: str = MISSING
    camera_truth: Optional[LensParams] = MISSING   # None: the published camera calibration.truth names
    metrics: str = MISSING
    plots_dir: str = MISSING
    n_targets: int = MISSING
    distance_mm: list[float] = MISSING
    angle_deg: list[float] = MISSING
    angle_axis: str = MISSING
    margin: float = MISSING
    plane_camera: str = MISSING
    rgbd_camera: PinholeParams = MISSING
    camera_mount: MountConfig = MISSING
    errors: ErrorSources = MISSING
    pixel_noise_px: Optional[float] = MISSING
    picking_point_noise_px: Optional[float] = MISSING
    detector_metrics: str = MISSING
    detector_group: str = MISSING
    detector_statistic: str = MISSING
    noise_sweep: NoiseSweepConfig = MISSING
    off_plane_mm: OffPlaneConfig = MISSING
    berry: BerryConfig = MISSING
    depth: DepthConfig = MISSING
    picking_depth_window_px: int = MISSING
    rgbd_inputs: str = MISSING
    mask_head_resolution: int = MISSING
    stem_offset_mm: Optional[float] = MISSING
    extrinsic_noise: ExtrinsicNoiseConfig = MISSING
    robot_noise_mm: float = MISSING
    tolerance_mm: float = MISSING
    sweep: SweepConfig = MISSING

    def __post_init__(self):
        if self.plane_camera not in ("p2", "d435i"):
            raise ValueError(f"plane_camera must be 'p2' or 'd435i', got {self.plane_camera!r}")
        if self.angle_axis not in ("x", "z"):
            raise ValueError(f"angle_axis must be 'z' (turned about the vertical) or 'x' (tilted), got {self.angle_axis!r}")
        if self.detector_group not in DETECTOR_GROUPS:
            raise ValueError(f"detector_group must be one of {DETECTOR_GROUPS}, got {self.detector_group!r}")
        if self.detector_statistic not in DETECTOR_STATISTICS:
            raise ValueError(f"detector_statistic must be one of {DETECTOR_STATISTICS}, got {self.detector_statistic!r}")
        if self.rgbd_inputs not in RGBD_INPUTS:
            raise ValueError(f"rgbd_inputs must be one of {RGBD_INPUTS}, got {self.rgbd_inputs!r}")
        if self.mask_head_resolution < 2:
            raise ValueError(f"mask_head_resolution must be >= 2 (Mask R-CNN: 28), got {self.mask_head_resolution}")
        if self.stem_offset_mm is not None and self.stem_offset_mm < 0:
            raise ValueError(f"stem_offset_mm must be >= 0 or null (Dataset-1's median peduncle radius), got {self.stem_offset_mm}")
        for key in ("pixel_noise_px", "picking_point_noise_px"):
            v = getattr(self, key)
            if v is not None and v < 0:
                raise ValueError(f"{key} must be >= 0 or null (the detector's), got {v}")
        if len(self.noise_sweep.noise_px) < 2 or sorted(self.noise_sweep.noise_px) != list(self.noise_sweep.noise_px):
            raise ValueError(f"noise_sweep.noise_px must be >= 2 increasing levels, got {self.noise_sweep.noise_px}")
        if self.noise_sweep.n_seeds < 2:
            raise ValueError(f"noise_sweep.n_seeds must be >= 2 (a spread over seeds), got {self.noise_sweep.n_seeds}")
