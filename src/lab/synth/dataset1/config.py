"""The schema of ``params.yaml``'s ``synth`` section (values live in params.yaml only).

Field order follows the section, so :func:`lab.params.to_dict` of a config lists the keys
as ``index.json`` has always recorded them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Optional

from ...camera import CameraModel, PinholeParams
from ...params import MISSING

__all__ = [
    "DensityConfig",
    "BerryConfig",
    "RipenessConfig",
    "LeavesConfig",
    "DepthNoiseConfig",
    "GlossConfig",
    "MaterialConfig",
    "FleshConfig",
    "FleshStagesConfig",
    "ShadingConfig",
    "SynthConfig",
    "camera_model",
    "depth_focal_px",
]


@dataclass
class DensityConfig:
    """Truncated normal of the flesh density, g/cm^3."""

    mean: float = MISSING
    sd: float = MISSING
    min: float = MISSING
    max: float = MISSING


@dataclass
class BerryConfig:
    length_mm: list[float] = MISSING
    width_ratio: list[float] = MISSING
    shape_a: list[float] = MISSING
    shape_b: list[float] = MISSING
    density_g_cm3: DensityConfig = MISSING
    picking_point_mm: list[float] = MISSING
    peduncle_radius_mm: list[float] = MISSING


@dataclass
class RipenessConfig:
    """Probability of each ripeness stage (normalised when drawn)."""

    unripe: float = MISSING
    semi_ripe: float = MISSING
    nearly_ripe: float = MISSING
    ripe: float = MISSING
    over_ripe: float = MISSING


@dataclass
class LeavesConfig:
    front: list[int] = MISSING
    back: list[int] = MISSING
    background_m: list[float] = MISSING


@dataclass
class DepthNoiseConfig:
    """D435i depth model (see :mod:`lab.synth.dataset1.depth`); ``focal_px`` None: the colour fx."""

    subpixel: float = MISSING
    baseline_m: float = MISSING
    focal_px: Optional[float] = MISSING
    unit_mm: Optional[float] = MISSING
    min_range_m: float = MISSING
    max_range_m: float = MISSING
    stereo_shadow: bool = MISSING
    edge_jump_m: float = MISSING
    edge_hole_p: float = MISSING
    specular_threshold: float = MISSING
    specular_hole_p: float = MISSING
    dropout_p: float = MISSING


@dataclass
class GlossConfig:
    """Blinn-Phong highlight of a material: specular strength and exponent."""

    ks: float = MISSING
    shininess: float = MISSING


@dataclass
class MaterialConfig(GlossConfig):
    """A material of one albedo (0-1 RGB) and its highlight."""

    rgb: list[float] = MISSING


@dataclass
class FleshConfig:
    """The flesh of one ripeness stage: albedo before the ripening front (``pale``) and
    after it (``red``), 0-1 RGB, and its specular strength."""

    pale: list[float] = MISSING
    red: list[float] = MISSING
    ks: float = MISSING


@dataclass
class FleshStagesConfig:
    """:class:`FleshConfig` per ripeness stage (the stages of :class:`RipenessConfig`)."""

    unripe: FleshConfig = MISSING
    semi_ripe: FleshConfig = MISSING
    nearly_ripe: FleshConfig = MISSING
    ripe: FleshConfig = MISSING
    over_ripe: FleshConfig = MISSING


@dataclass
class ShadingConfig:
    """``synth.shading``: the renderer's materials (Lambert + Blinn-Phong, :mod:`.render`)."""

    ambient: float = MISSING               # share of the light every surface gets
    flesh: FleshStagesConfig = MISSING
    flesh_shininess: float = MISSING
    achene_on_red: list[float] = MISSING   # achene albedo on ripe flesh, 0-1 RGB
    achene_on_pale: list[float] = MISSING  # ... and on pale flesh
    leaf: GlossConfig = MISSING            # leaf albedo: drawn per leaf (placement)
    stem: MaterialConfig = MISSING         # truss stems
    calyx: MaterialConfig = MISSING
    peduncle: MaterialConfig = MISSING
    mulch_rgb: list[float] = MISSING       # background plane albedo, mulch
    foliage_rgb: list[float] = MISSING     # ... distant foliage

    def __post_init__(self):
        rgbs = {"achene_on_red": self.achene_on_red, "achene_on_pale": self.achene_on_pale,
                "stem.rgb": self.stem.rgb, "calyx.rgb": self.calyx.rgb, "peduncle.rgb": self.peduncle.rgb,
                "mulch_rgb": self.mulch_rgb, "foliage_rgb": self.foliage_rgb}
        for stage in ("unripe", "semi_ripe", "nearly_ripe", "ripe", "over_ripe"):
            f = getattr(self.flesh, stage)
            rgbs[f"flesh.{stage}.pale"], rgbs[f"flesh.{stage}.red"] = f.pale, f.red
        for k, v in rgbs.items():
            if len(v) != 3 or not all(0.0 <= c <= 1.0 for c in v):
                raise ValueError(f"shading.{k} must be 3 RGB values in [0, 1], got {list(v)}")


@dataclass
class SynthConfig:
    """``params.yaml`` section ``synth``: load it with
    ``lab.params.load_config(SynthConfig, params, section="synth")``."""

    seed: int = MISSING
    n_images: int = MISSING
    camera: PinholeParams = MISSING
    berries_per_image: list[int] = MISSING
    clusters_per_image: list[int] = MISSING
    distance_m: list[float] = MISSING
    pitch_deg: list[float] = MISSING
    berry: BerryConfig = MISSING
    ripeness_p: RipenessConfig = MISSING
    leaves: LeavesConfig = MISSING
    depth_noise: DepthNoiseConfig = MISSING
    min_visible_px: int = MISSING
    min_visible_fraction: float = MISSING
    clip_m: float = MISSING
    odepth_range_m: list[float] = MISSING
    pc_stride: int = MISSING
    rgb_noise: float = MISSING
    shading: ShadingConfig = MISSING
    out_dir: str = MISSING
    metrics: str = MISSING


def camera_model(cfg: SynthConfig) -> CameraModel:
    """The (pinhole) :class:`~lab.camera.CameraModel` of ``cfg.camera``."""
    return CameraModel.from_params(dataclasses.asdict(cfg.camera))


def depth_focal_px(cfg: SynthConfig) -> float:
    """Focal length of the depth model: ``depth_noise.focal_px``, or the colour fx when null
    (depth aligned to colour, as params.yaml documents)."""
    return float(cfg.depth_noise.focal_px or cfg.camera.fx)
