"""Localization error of a picking target: P2's vertical-plane hypothesis against RGB-D.

A simulation of P2's experiment. A camera faces a vertical cultivation plane at a working
distance (perpendicular, camera centre to plane) of 350-650 mm, turned by a camera angle
of -15..15 deg about the vertical (``angle_axis: z``) or horizontal (``x``) axis. Each
target is a berry (a sphere) hanging from a vertical peduncle (a thin cylinder); its
centre lies on the plane or off it by a deviation (positive = towards the camera). The
same scene is seen by P2's RGB camera (the calibration stage's ``camera.json`` against its
truth K) and by a D435i RGB-D camera at the same pose. Four methods estimate a 3-D target
in the robot-base frame:

``plane_box_centre``
    (a) P2: the detected box centre's ray meets the plane -> the berry centre.
``plane_picking_point``
    (b) the detected picking point's ray meets the plane -> the picking point.
``rgbd_mask_median``
    (c) median D435i depth over the berry mask, corrected from the visible surface to
    the centre with the berry radius measured from the mask, at the box centre -> the
    berry centre. The mask is the one a detector gives (:func:`detector_mask`: Mask
    R-CNN's 28 x 28 mask, moved by the detector's measured box-centre error).
``rgbd_picking_point``
    (d) the D435i depth in a small window around the picking point, checked against the
    berry's depth range from its mask by :func:`lab.picking.picking_point_3d` (the rule the
    detection stage and the robot use: the backdrop is rejected and the berry's depth used),
    plus a stem offset measured from the data (Dataset-1's median peduncle radius,
    :func:`resolve_stem_offset`) where the window's depth was kept, back-projected at the
    picking point -> the picking point.

``rgbd_inputs: annotated`` runs (c), (d) as the stage did before issue 24, on the ray-cast
mask and the true stem radius where the ray hit the peduncle: truth a camera lacks, kept
only to show what changed.

Error sources, each switchable in params (``errors``): pixel noise of the detected
points (by default the detection stage's measured error, ``detector_metrics``, carried to
P2's camera as an angle; ``pixel_noise_px`` / ``picking_point_noise_px`` override it), calibration error (recovered K and distortion used for a scene rendered with the
true ones), berries off the plane, the D435i depth noise (``sigma_z = z^2 s / (f B)``,
then 1 mm quantisation) and a hand-eye (extrinsics) error. Table 4's arm run adds an
isotropic robot positioning error on top of each vision error.

Frames: robot base x right along the plane, y forward (towards the plane), z up;
camera frame as OpenCV. Public results are in millimetres.

Besides Table 2 at the detector's error, the stage sweeps the pixel noise (0-30 px on P2's
camera) and solves for the noise P2's 4.23 mm implies, with its spread over seeds.

One job per module: ``config`` (the params schema, P2's figures), ``simulation`` (the
simulation), ``tables`` (Table 2 / 4, scene sweeps), ``detector`` (the detection stage's
errors, px <-> angle), ``noise`` (the noise sweep and its inverse), ``stage`` (the stage's
runs, metrics and plots).
"""


from .config import (
    DETECTOR_GROUPS,
    DETECTOR_STATISTICS,
    METHODS,
    RGBD_INPUTS,
    P2_TABLE2,
    P2_TABLE4,
    BerryConfig,
    DepthConfig,
    ErrorSources,
    LocalizationConfig,
    MountConfig,
    NoiseSweepConfig,
    SweepConfig,
)
from .detector import (
    CAMERA_KEYS,
    DETECTED_POINTS,
    convert_pixel_error,
    detector_angles,
    detector_noise_px,
    focal_length_px,
    per_axis_sd,
    pixel_error_to_angle,
    read_detector_errors,
    read_detector_segm,
    SEGM_IOU_THRESHOLDS,
)
from .noise import implied_noise, noise_curve, noise_sweep, pooled_table, solve_noise, with_noise
from .simulation import (Cameras, build_cameras, simulated_camera_pose, plane_error_closed_form, simulate, detector_mask,
                         mask_median_depth, nearest_picking_depth, picking_rule, median_peduncle_radius,
                         resolve_stem_offset)
from .stage import (
    TABLE2_COLUMNS,
    TABLE2_METHOD,
    RGBD_METHODS,
    RGBD_TABLE_STATS,
    rgbd_inputs_table,
    resolve_noise,
    run_stage,
    stage_metrics,
    table2,
    table4_with_p2,
    with_p2,
    write_plots,
)
from .tables import SWEEP_VARIABLES, TABLE_STATS, crossover, error_table, sweep, sweep_wide
from .report import (camera_truth, intrinsics_table, depth_sd_at, settings_table, implied_table, crossover_table,
                     off_plane_differences, check_stage, mask_iou_shares, mask_quality_table)

__all__ = [
    "LocalizationConfig", "ErrorSources", "MountConfig", "BerryConfig", "DepthConfig", "SweepConfig", "NoiseSweepConfig",
    "METHODS", "P2_TABLE2", "P2_TABLE4", "DETECTOR_GROUPS", "DETECTOR_STATISTICS",
    "Cameras", "build_cameras", "simulated_camera_pose", "plane_error_closed_form", "simulate",
    "RGBD_INPUTS", "detector_mask", "mask_median_depth", "nearest_picking_depth", "picking_rule", "median_peduncle_radius",
    "resolve_stem_offset",
    "TABLE_STATS", "SWEEP_VARIABLES", "error_table", "sweep", "sweep_wide", "crossover",
    "DETECTED_POINTS", "CAMERA_KEYS", "read_detector_errors", "focal_length_px", "pixel_error_to_angle",
    "convert_pixel_error", "per_axis_sd", "detector_angles", "detector_noise_px", "read_detector_segm",
    "SEGM_IOU_THRESHOLDS", "mask_iou_shares", "mask_quality_table",
    "with_noise", "noise_sweep", "noise_curve", "solve_noise", "implied_noise", "pooled_table",
    "TABLE2_METHOD", "TABLE2_COLUMNS", "RGBD_METHODS", "RGBD_TABLE_STATS", "rgbd_inputs_table", "resolve_noise", "run_stage", "table2", "with_p2", "table4_with_p2",
    "stage_metrics", "write_plots",
    "camera_truth", "intrinsics_table", "depth_sd_at", "settings_table", "implied_table", "crossover_table", "off_plane_differences", "check_stage",
]
