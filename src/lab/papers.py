"""Every published figure of the two papers the reports print beside the lab's own.

Transcribed once, here, from the papers' tables and text; each constant cites where it
stands. Reports and metrics take them from this module and nowhere else.

- **P1**: Tafuro, Adewumi, Parsa, Amir, Debnath, "Strawberry picking point localization
  ripeness and weight estimation", ICRA 2022, pp. 2295-2302.
- **P2**: the UR5e harvesting framework (chessboard calibration, a detector, the
  vertical-plane hypothesis, XML-RPC to the robot).

Where a paper disagrees with itself both readings are kept and the disagreement noted.

>>> P1_WEIGHT_PCW["rf_p1_pca"][0.20]
81.99
>>> P2_TABLE2_LOCALIZATION_MM["mean"]
4.23
"""

from __future__ import annotations

__all__ = [
    "P1", "P2",
    "P1_TABLE2_DATASETS", "P1_TABLE3", "P1_TABLE3_NOTE", "P1_TRAINING_ITERATIONS",
    "P1_WEIGHT_PCW", "P1_PCW_TOLERANCES", "P1_WEIGHT_GOAL_ACCURACY_PCT",
    "P2_TABLE1_CALIBRATION", "P2_TABLE2_LOCALIZATION_MM", "P2_TABLE3_DETECTOR",
    "P2_ABSTRACT_DETECTOR", "P2_TABLE4_ROBOT_MM", "P2_TABLE5_ILLUMINATION_PCT",
    "table3_rows", "CAMERAS", "camera_params",
]

P1 = "Tafuro et al., ICRA 2022"
P2 = "P2 (UR5e harvesting framework)"

#: P1 Table II: images and berries of its two data sets
P1_TABLE2_DATASETS = {
    "dataset1": {"images": 1588, "pluckable": 1757, "unpluckable": 656, "keypoint_berries": 2413, "weighed": 1910},
    "dataset2": {"images": 3100, "pluckable": 3659, "unpluckable": 14279, "keypoint_berries": 10999, "weighed": None},
}

#: P1 Table III: AP (%) at IoU 0.5 / 0.7 / 0.9; key-point AP averaged over OKS sigmas
#: 0.5, 0.3, 0.1 (P1 Sec. V-B). Rows as the table labels them (see :data:`P1_TABLE3_NOTE`).
P1_TABLE3 = {
    "dataset1": {
        "R50-FPN": {"segm_pluckable": (93.32, 90.97, 83.55), "segm_unpluckable": (59.46, 53.61, 42.91),
                    "kp_pluckable": (91.27, 89.10, 81.90), "kp_unpluckable": (51.36, 46.20, 37.30)},
        "X101": {"segm_pluckable": (94.19, 92.83, 88.70), "segm_unpluckable": (61.12, 56.22, 45.64),
                 "kp_pluckable": (92.71, 91.40, 87.74), "kp_unpluckable": (61.26, 56.52, 46.84)},
    },
    "dataset2": {
        "X101-FPN": {"segm_pluckable": (71.12, 64.70, 43.24), "segm_unpluckable": (76.83, 74.52, 68.79),
                     "kp_pluckable": (64.32, 58.93, 39.92), "kp_unpluckable": (73.26, 71.39, 66.46)},
        "X101": {"segm_pluckable": (72.12, 66.84, 47.86), "segm_unpluckable": (78.09, 76.65, 70.30),
                 "kp_pluckable": (59.29, 54.40, 42.12), "kp_unpluckable": (74.67, 71.45, 65.30)},
    },
}
P1_TABLE3_NOTE = (
    "P1's Table III labels its Dataset-1 rows R50-FPN and X101 and its Dataset-2 rows X101-FPN and X101, "
    "while its text (Sec. V-B) attributes the Dataset-1 figures 94.19 and 88.70 to X101-FPN; the table's "
    "labels are kept."
)

#: P1 Sec. V-A: training iterations
P1_TRAINING_ITERATIONS = {"dataset1": 2200, "dataset2": 20000}

#: P1 Fig. 3 and Sec. V-C: PCW (%) at a relative tolerance
P1_WEIGHT_PCW = {
    "rf_p1_pca": {0.05: 29.63, 0.20: 81.99},
    "rf_p1": {0.05: 28.32, 0.20: 81.36},
    "pointnet": {0.10: 23.00, 0.20: 41.90},
    "pointnet++": {0.10: 27.23, 0.20: 48.30},
    "pointconv": {0.10: 15.5, 0.20: 28.90},
    "dgcn": {0.20: 44.20},
    "gcn": {0.20: 44.30},
    "hgnn": {0.20: 46.10},
    "efficientnet_b0_two_stream": {0.20: 67.10},
    "efficientnet_b7_two_stream": {0.20: 68.21},
}
#: P1 Fig. 3: the tolerances on its PCW axis
P1_PCW_TOLERANCES = (0.05, 0.10, 0.15, 0.20, 0.25, 0.30)
#: P1 Sec. IV-B: the weight accuracy punnet sorting needs (%)
P1_WEIGHT_GOAL_ACCURACY_PCT = (80, 90)

#: P2 Table 1: the calibrated camera (25 views of a 9x6 chessboard)
P2_TABLE1_CALIBRATION = {
    "width": 1920, "height": 1080, "n_images": 25, "pattern": (9, 6),
    "fx": 1385.42, "fy": 1382.17, "cx": 963.58, "cy": 544.21,
    "k1": 0.0524, "k2": -0.1241, "p1": -0.0008, "p2": 0.0013, "k3": 0.0895,
    "mean_reprojection_error_px": 0.184,
}
#: the published cameras a params value names (``calibration.truth: p2_table1``): the numbers
#: live here once, params.yaml holds the name DVC tracks (and this file is a dep of every stage
#: that reads one)
CAMERAS = {"p2_table1": P2_TABLE1_CALIBRATION}
_CAMERA_KEYS = ("width", "height", "fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def camera_params(name: str) -> dict:
    """The intrinsics of published camera ``name`` (a key of :data:`CAMERAS`) as a params
    mapping: fx fy cx cy width height k1 k2 p1 p2 k3.

    >>> camera_params("p2_table1")["fx"]
    1385.42
    """
    if name not in CAMERAS:
        raise ValueError(f"unknown published camera {name!r}; one of {', '.join(sorted(CAMERAS))}")
    return {k: CAMERAS[name][k] for k in _CAMERA_KEYS}


#: P2 Table 2: localization error of the vertical-plane hypothesis (50 points)
P2_TABLE2_LOCALIZATION_MM = {"n_points": 50, "mean": 4.23, "std": 1.85, "max": 8.42, "min": 0.91,
                             "distance_mm": (350, 650), "angle_deg": (-15, 15)}
#: P2 Table 3: the detector
P2_TABLE3_DETECTOR = {"precision": 0.90, "recall": 0.86, "map50": 0.93, "map50_95": 0.68, "inference_ms": 2.8, "fps": 357}
#: P2 abstract: detector figures that disagree with its Table 3 (both are the paper's)
P2_ABSTRACT_DETECTOR = {"precision": 0.842, "recall": 0.761, "map50_95": 0.374, "latency_ms": 6.5}
#: P2 Table 4: the arm
P2_TABLE4_ROBOT_MM = {"mean_positioning_error": 4.87, "max_deviation": 9.14, "repeatability": 1.12,
                      "successful_trials": (46, 50)}
#: P2 Table 5: the detector under three illuminations (%)
P2_TABLE5_ILLUMINATION_PCT = {
    "normal": {"precision": 88.5, "recall": 81.2, "map50": 84.7},
    "low": {"precision": 81.3, "recall": 74.6, "map50": 76.2},
    "high": {"precision": 84.1, "recall": 78.9, "map50": 80.4},
}


def table3_rows(dataset: str) -> list[dict]:
    """P1 Table III for one data set as flat rows: backbone, task, class, AP at IoU 0.5/0.7/0.9.

    >>> table3_rows("dataset2")[0]["AP50"]
    71.12
    """
    rows = []
    for backbone, cells in P1_TABLE3.get(dataset, {}).items():
        for key, (ap50, ap70, ap90) in cells.items():
            task, cls = key.split("_", 1)
            rows.append({"backbone": backbone, "task": task, "class": cls, "AP50": ap50, "AP70": ap70, "AP90": ap90})
    return rows
