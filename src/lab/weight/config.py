"""Schema of the ``weight`` section of ``params.yaml`` (types only: the values live there).

>>> from lab.params import load_config
>>> sweep = load_config(SweepConfig, {"keypoint_px": [0, 2.5], "axis_refit": 3, "mask_px": [-2, 2]}, section="weight.sweep")
>>> sweep.keypoint_px, sweep.mask_px
([0.0, 2.5], [-2, 2])
>>> load_config(SweepConfig, {"keypoint_px": [0], "axis_refit": 3, "mask_px": [1.5]}, section="weight.sweep")
Traceback (most recent call last):
...
lab.params.ConfigError: params.yaml section 'weight.sweep': key 'mask_px[0]': Value '1.5' of type 'float' could not be converted to Integer
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Optional

from ..camera import PinholeParams
from ..params import MISSING

__all__ = [
    "FeaturesConfig",
    "RFConfig",
    "SVRConfig",
    "PointNetConfig",
    "CNNConfig",
    "PunnetConfig",
    "RevolutionConfig",
    "SweepConfig",
    "EndToEndConfig",
    "WeightConfig",
]


@dataclass
class FeaturesConfig:
    """Per-berry cloud cleaning, shell closing and the deep baselines' inputs."""

    gate_k: float = MISSING          # depth gate: |z - median| <= max(k * 1.4826 MAD, gate_min_m)
    gate_min_m: float = MISSING
    max_points: int = MISSING        # subsample before SOR / hull (0: keep all)
    sor_neighbors: int = MISSING     # Open3D statistical outlier removal (0: off)
    sor_std: float = MISSING
    min_points: int = MISSING        # fewer valid points: the berry is skipped
    rim: str = MISSING               # mirror plane: "axis" (the solid of revolution's axis depth), "edge" or "all"
    rim_quantile: float = MISSING
    hist_range: Any = MISSING        # [lo_mm, hi_mm] (fixed, metric) or "berry" (the berry's own min..max)
    hist_points: str = MISSING       # the histogram's depths: "all" gated mask pixels or the cleaned "cloud" subsample
    pn_points: int = MISSING         # points per cloud for PointNet
    occlusion_step_mm: float = MISSING  # border_occlusion: a surface this much nearer just outside the mask hides the berry
    crop_px: int = MISSING           # CNN window, pixels
    cnn_px: int = MISSING            # CNN input side after resizing


@dataclass
class RevolutionConfig:
    """The solid of revolution about the top -> bottom key-point axis (:mod:`.revolution`)."""

    slice_px: float = MISSING        # slice width along the axis, pixels (>= a pixel's footprint, 1.42)
    axis_refit: int = MISSING        # re-fits of the axis to the mask's mid-points (0: the key-points' axis)
    end_margin_px: float = MISSING   # slices run this far past either key-point
    radius: str = MISSING            # "max" / "mean" of the two sides' half-widths, or "hull" (concave envelope)
    tilt: bool = MISSING             # fit the axis's lean towards the camera from the depth

    def __post_init__(self):
        if self.radius not in ("max", "mean", "hull"):
            raise ValueError(f"radius must be 'max', 'mean' or 'hull', got {self.radius!r}")


@dataclass
class EndToEndConfig:
    """The camera-only path (:mod:`.camera_only`): depth-refined masks and the key-point axis check."""

    refine: bool = MISSING           # refine the detector's mask with the depth (refine_mask_depth)
    grow_px: int = MISSING           # the refined mask may grow this far past the coarse one
    depth_front: float = MISSING     # depth range: median - depth_front x apparent radius ...
    depth_back: float = MISSING      # ... to median + depth_back x apparent radius
    noise_mm: float = MISSING        # ... widened by the depth noise on either side
    hole_px: int = MISSING           # depth holes of the coarse mask within this of the blob join it
    keypoints: bool = MISSING        # use the predicted top / bottom key-points when they agree with the mask
    kp_max_angle_deg: float = MISSING  # agreement: key-point axis vs the mask's principal axis
    kp_min_span: float = MISSING     # agreement: the key-points span this share of the mask along their axis
    kp_max_out_px: float = MISSING   # agreement: each key-point this close to the mask
    occluded_border_min: float = MISSING  # border_occlusion at least this: the berry is occluded (camera cue)
    kp_occluded_out_px: float = MISSING  # an occluded berry's key-points may lie this far outside its visible mask
    axis_refit: int = MISSING        # re-fits of a trusted key-point axis to the mask


@dataclass
class SweepConfig:
    """Noise sweeps of the solid of revolution (the report's robustness table)."""

    keypoint_px: list[float] = MISSING   # Gaussian noise on the top / bottom key-points, sd per axis, px
    axis_refit: int = MISSING            # re-fits of the axis to the mask under key-point noise
    mask_px: list[int] = MISSING         # mask dilation (> 0) / erosion (< 0), px


@dataclass
class RFConfig:
    n_estimators: int = MISSING
    max_depth: Optional[int] = MISSING
    min_samples_leaf: int = MISSING
    max_features: Any = MISSING      # a fraction or "sqrt" / "log2"
    n_jobs: int = MISSING


@dataclass
class SVRConfig:
    C: float = MISSING
    epsilon: float = MISSING
    gamma: Any = MISSING             # "scale", "auto" or a float


@dataclass
class PointNetConfig:
    epochs: int = MISSING
    width: int = MISSING
    batch_size: int = MISSING
    lr: float = MISSING
    weight_decay: float = MISSING
    scale_m: float = MISSING         # fixed normalisation scale (keeps the berry's size)
    translate: float = MISSING       # augmentation: translation perpendicular to the depth axis
    rotate: bool = MISSING           # augmentation: rotation about the depth axis
    threads: int = MISSING


@dataclass
class CNNConfig:
    epochs: int = MISSING
    width: int = MISSING
    batch_size: int = MISSING
    lr: float = MISSING
    weight_decay: float = MISSING
    threads: int = MISSING


@dataclass
class PunnetConfig:
    label_g: float = MISSING
    margin: float = MISSING
    n_stream: int = MISSING


@dataclass
class WeightConfig:
    """The whole ``weight`` section."""

    seed: int = MISSING
    data_dir: str = MISSING
    camera: PinholeParams = MISSING            # for samples whose _truth.json has no camera
    masks: str = MISSING                       # "gt" or "pred"
    predictions: str = MISSING
    predictions_images: Optional[str] = MISSING  # the COCO file whose image ids the predictions use (null: Dataset-1 ids)
    match_iou: float = MISSING
    score_min: float = MISSING
    score_min_fallback: float = MISSING        # end to end: used when fewer than e2e_min_berries match at score_min
    e2e_min_berries: int = MISSING
    limit_images: int = MISSING                # 0: all images
    n_jobs: int = MISSING
    features: FeaturesConfig = MISSING
    revolution: RevolutionConfig = MISSING
    sweep: SweepConfig = MISSING
    end_to_end: EndToEndConfig = MISSING
    occluded_below: float = MISSING            # report split: a berry with a true visible fraction below is "occluded"
    seeds: list[int] = MISSING
    test_size: float = MISSING
    methods: list[str] = MISSING
    rf: RFConfig = MISSING
    svr: SVRConfig = MISSING
    deep_seeds: Optional[int] = MISSING        # null: every split
    pointnet: PointNetConfig = MISSING
    cnn: CNNConfig = MISSING
    punnet: PunnetConfig = MISSING
    benchmark_berries: int = MISSING
    fig2_berries: int = MISSING
    metrics: str = MISSING
    plots: str = MISSING

    def __post_init__(self):
        if self.masks not in ("gt", "pred"):
            raise ValueError(f"masks must be 'gt' or 'pred', got {self.masks!r}")
        if self.features.hist_points not in ("all", "cloud"):
            raise ValueError(f"features.hist_points must be 'all' or 'cloud', got {self.features.hist_points!r}")
        if self.features.rim not in ("axis", "edge", "all"):
            raise ValueError(f"features.rim must be 'axis', 'edge' or 'all', got {self.features.rim!r}")
