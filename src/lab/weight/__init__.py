"""Strawberry weight from a single RGB-D view: P1's point-cloud features, models, PCW.

P1 (Tafuro et al., ICRA 2022, Sect. IV-C, Fig. 2-3): the instance mask cuts the depth map,
the pixels become a camera-frame cloud, its mirrored-shell convex hull and principal axis
give the features, a Random Forest maps them to grams; PCW at a tolerance t is the share of
berries with ``|pred - true| / true <= t``.

- :mod:`.config` -- the schema of the ``weight`` section of ``params.yaml``;
- :mod:`.features` -- one berry: cloud cleaning, closed shell, hull, PCA, the feature vector;
- :mod:`.revolution` -- one berry: the metric solid of revolution about its key-point axis;
- :mod:`.data` -- masks (truth or predicted) and features of a Dataset-1 folder;
- :mod:`.evaluation` -- image splits, PCW, MAE, the tabular models, the oracle;
- :mod:`.deep` -- the PointNet and two-stream CNN baselines;
- :mod:`.punnets` -- punnet sorting with estimated weights;
- :mod:`.ablation` -- every method on every split, summaries, the paired PCA effect, curves;
- :mod:`.benchmark` -- feature-extraction speed;
- :mod:`.camera_only` -- what a camera + the detector give: depth-refined masks, the trusted axis, the occlusion cue, each method's inputs;
- :mod:`.endtoend` -- the weight of the detected berries (predicted masks and key-points);
- :mod:`.tables` -- the report's small tables.
"""

from .ablation import (CAMERA_ONLY_EXCLUDED, DEEP_METHODS, VOLUME_METHODS, best_camera_only, noise_sweep, p1_comparison,
                       pca_effect, pcw_curves, predict_method, residual_predict, run_ablation, split_summary, summarise, volume_predict,
                       write_pcw_curves)
from .benchmark import benchmark_features
from .config import (CNNConfig, EndToEndConfig, FeaturesConfig, PointNetConfig, PunnetConfig, RevolutionConfig, RFConfig, SVRConfig,
                     SweepConfig, WeightConfig)
from .data import WeightData, berry_instances, berry_masks, extract_dataset, load_predictions, sweep_columns
from .camera_only import (ANNOTATED_INPUTS, CAMERA_ONLY_INPUTS, border_occlusion, detector_berry, keypoint_axis,
                          method_inputs, refine_mask_depth)
from .endtoend import TRAINED_ON, camera_only_berries, coco_stems, end_to_end
from .tables import TABLE_KEYS, end_to_end_note, end_to_end_table, split_table, sweep_table
from .revolution import REVOLUTION_COLUMNS, fit_density, perturb_mask, rectifying_rotation, revolution_volume
from .deep import train_predict_cnn, train_predict_pointnet
from .features import (FEATURE_GROUPS, FEATURE_SETS, N_BINS, SkipBerry, berry_features, berry_geometry, clean_cloud,
                       closed_shell, cnn_input, convex_hull, feature_columns, hull_volume)
from .evaluation import fit_predict_tabular, image_splits, mae, oracle_predict, pcw
from .punnets import compare_punnets, punnet_comparison, sort_punnets
from .report import (ERROR_BIN_METHODS, check_weight_stage, figure2_examples, median_error_by_bin, occlusion_split,
                     pcw_plot_series)

__all__ = [
    # config
    "WeightConfig", "FeaturesConfig", "RFConfig", "SVRConfig", "PointNetConfig", "CNNConfig",
    "PunnetConfig", "RevolutionConfig", "SweepConfig", "EndToEndConfig",
    # solid of revolution
    "REVOLUTION_COLUMNS", "rectifying_rotation", "revolution_volume", "perturb_mask", "fit_density",
    # features
    "N_BINS", "FEATURE_GROUPS", "FEATURE_SETS", "SkipBerry", "feature_columns", "clean_cloud", "closed_shell",
    "convex_hull", "hull_volume", "berry_features", "berry_geometry", "cnn_input",
    # data
    "WeightData", "load_predictions", "berry_masks", "berry_instances", "sweep_columns", "extract_dataset",
    # evaluation protocol
    "image_splits", "pcw", "mae", "fit_predict_tabular", "oracle_predict",
    # deep baselines
    "train_predict_pointnet", "train_predict_cnn",
    # punnets
    "sort_punnets", "punnet_comparison", "compare_punnets",
    # ablation
    "DEEP_METHODS", "VOLUME_METHODS", "CAMERA_ONLY_EXCLUDED", "run_ablation", "predict_method", "volume_predict", "residual_predict",
    "summarise",
    "best_camera_only", "noise_sweep", "split_summary", "pca_effect", "pcw_curves", "write_pcw_curves", "p1_comparison",
    # end to end
    "coco_stems", "end_to_end", "camera_only_berries", "TRAINED_ON",
    # camera-only inputs
    "CAMERA_ONLY_INPUTS", "ANNOTATED_INPUTS", "method_inputs", "refine_mask_depth", "border_occlusion",
    "keypoint_axis", "detector_berry",
    # report tables
    "TABLE_KEYS", "sweep_table", "split_table", "end_to_end_note", "end_to_end_table",
    # benchmark
    "benchmark_features",
    # the notebook's figures and checks
    "ERROR_BIN_METHODS", "pcw_plot_series", "occlusion_split", "median_error_by_bin", "figure2_examples",
    "check_weight_stage",
]
