"""Strawberry weight from a single RGB-D view: P1's point-cloud features, models, PCW.

P1 (Tafuro et al., ICRA 2022, Sect. IV-C, Fig. 2-3): the instance mask cuts the depth map,
the pixels become a camera-frame cloud, its mirrored-shell convex hull and principal axis
give the features, a Random Forest maps them to grams; PCW at a tolerance t is the share of
berries with ``|pred - true| / true <= t``.

- :mod:`.config` -- the schema of the ``weight`` section of ``params.yaml``;
- :mod:`.features` -- one berry: cloud cleaning, closed shell, hull, PCA, the feature vector;
- :mod:`.data` -- masks (truth or predicted) and features of a Dataset-1 folder;
- :mod:`.protocol` -- image splits, PCW, MAE, the tabular models, the oracle;
- :mod:`.deep` -- the PointNet and two-stream CNN baselines;
- :mod:`.punnets` -- punnet sorting with estimated weights;
- :mod:`.ablation` -- every method on every split, summaries, the paired PCA effect, curves;
- :mod:`.benchmark` -- feature-extraction speed.
"""

from .ablation import DEEP_METHODS, p1_comparison, pca_effect, pcw_curves, run_ablation, summarise, write_pcw_curves
from .benchmark import benchmark_features
from .config import (CNNConfig, FeaturesConfig, PointNetConfig, PunnetConfig, RFConfig, SVRConfig,
                     WeightConfig)
from .data import WeightData, berry_masks, extract_dataset, load_predictions
from .deep import train_predict_cnn, train_predict_pointnet
from .features import (FEATURE_GROUPS, FEATURE_SETS, N_BINS, SkipBerry, berry_features, berry_geometry, clean_cloud,
                       closed_shell, cnn_input, convex_hull, feature_columns, hull_volume)
from .protocol import fit_predict_tabular, image_splits, mae, oracle_predict, pcw
from .punnets import compare_punnets, punnet_comparison, sort_punnets

__all__ = [
    # config
    "WeightConfig", "FeaturesConfig", "RFConfig", "SVRConfig", "PointNetConfig", "CNNConfig",
    "PunnetConfig",
    # features
    "N_BINS", "FEATURE_GROUPS", "FEATURE_SETS", "SkipBerry", "feature_columns", "clean_cloud", "closed_shell",
    "convex_hull", "hull_volume", "berry_features", "berry_geometry", "cnn_input",
    # data
    "WeightData", "load_predictions", "berry_masks", "extract_dataset",
    # protocol
    "image_splits", "pcw", "mae", "fit_predict_tabular", "oracle_predict",
    # deep baselines
    "train_predict_pointnet", "train_predict_cnn",
    # punnets
    "sort_punnets", "punnet_comparison", "compare_punnets",
    # ablation
    "DEEP_METHODS", "run_ablation", "summarise", "pca_effect", "pcw_curves", "write_pcw_curves", "p1_comparison",
    # benchmark
    "benchmark_features",
]
