"""Schema of ``params.yaml``'s ``synth2`` section (the values live in params.yaml only).

Every range ``[lo, hi]`` is a domain-randomisation range: one value is drawn uniformly in
it per picture (or per object), from the stage's seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ...params import MISSING

__all__ = ["FleshStop", "RenderConfig", "CameraConfig", "LightConfig", "Synth2Config"]


def _check_range(name: str, r: list, lo: float = float("-inf"), hi: float = float("inf")) -> None:
    if len(r) != 2 or not (lo <= r[0] <= r[1] <= hi):
        raise ValueError(f"{name} must be [lo, hi] with {lo} <= lo <= hi <= {hi}, got {list(r)}")


@dataclass
class FleshStop:
    """One stop of the flesh's ripening continuum: ripeness (0 green .. 1 red) and its
    display RGB (0-255) under a neutral sun."""

    ripeness: float = MISSING
    rgb: list[float] = MISSING


@dataclass
class RenderConfig:
    """How a scene is painted (``synth2.render``): albedos and shapes, display scale 0-255."""

    n_leaves: list[int] = MISSING  # background leaves of the plant per picture (inclusive range)
    leaf_length_px: list[float] = MISSING  # leaflet length range
    leaf_value: list[float] = MISSING  # leaf albedo, HSV value 0-255
    leaf_saturation: list[float] = MISSING  # leaf albedo, HSV saturation 0-255
    leaf_sheen: list[float] = MISSING  # specular strength of the leaf cuticle, grey levels
    mulch_grey: list[float] = MISSING  # albedo of the grey plastic mulch, grey levels
    mulch_reflection: list[float] = MISSING  # sunlit reflections on the folds, grey levels
    mulch_tint: list[float] = MISSING  # RGB factors of the film's grey (a slight colour cast)
    mulch_grain: float = MISSING  # per-pixel grain of the plastic, grey levels (std)
    dust_density: float = MISSING  # fraction of mulch pixels with a dust speck
    n_streaks: list[int] = MISSING  # dried-water / dirt streaks on the mulch (inclusive range)
    n_drops: list[int] = MISSING  # water drops on the mulch (inclusive range)
    ripeness_pluckable: list[float] = MISSING  # ripeness 0 green .. 0.35 white .. 0.65 blush .. 1 red
    ripeness_unpluckable: list[float] = MISSING  # the same continuum, unpluckable berries
    shoulder_paleness: list[float] = MISSING  # ripeness lost at the shoulders (under the calyx)
    achene_spacing: float = MISSING  # achene lattice pitch / berry width
    n_speculars: list[int] = MISSING  # small highlights per 1,000 berry pixels (range)
    sepals: list[int] = MISSING  # sepals per calyx (inclusive range)
    peduncle_width_px: list[float] = MISSING  # clip range of the stem width
    occluder_margin_px: float = MISSING  # an occluding leaf overlaps the hidden part by this much
    hidden_point_radius_px: float = MISSING  # an occluded key-point is covered this far around
    flesh_stops: list[FleshStop] = MISSING  # flesh albedo along the ripening continuum, interpolated linearly

    def __post_init__(self) -> None:
        for k in ("n_leaves", "leaf_length_px", "leaf_value", "leaf_saturation", "leaf_sheen", "mulch_grey",
                  "mulch_reflection", "n_streaks", "n_drops", "shoulder_paleness", "n_speculars", "sepals",
                  "peduncle_width_px"):
            _check_range(f"synth2.render.{k}", getattr(self, k), 0)
        if len(self.mulch_tint) != 3 or min(self.mulch_tint) <= 0:
            raise ValueError(f"synth2.render.mulch_tint must be 3 positive RGB factors, got {list(self.mulch_tint)}")
        for k in ("ripeness_pluckable", "ripeness_unpluckable"):
            _check_range(f"synth2.render.{k}", getattr(self, k), 0, 1)
        r = [st.ripeness for st in self.flesh_stops]
        if len(r) < 2 or r != sorted(r) or r[0] != 0.0 or r[-1] != 1.0:
            raise ValueError(f"synth2.render.flesh_stops must run from ripeness 0 to 1 in increasing order, got {r}")
        for st in self.flesh_stops:
            if len(st.rgb) != 3 or not all(0 <= c <= 255 for c in st.rgb):
                raise ValueError(f"synth2.render.flesh_stops: rgb must be 3 values in [0, 255], got {list(st.rgb)}")


@dataclass
class CameraConfig:
    """Camera effects after the light (``synth2.camera``)."""

    background_defocus_px: list[float] = MISSING  # Gaussian sigma of the mulch and back leaves (farther)
    berry_defocus_px: list[float] = MISSING  # Gaussian sigma of the berry layer (the focus plane)
    motion_blur_px: list[float] = MISSING  # length of a linear motion-blur kernel
    jpeg_quality: list[int] = MISSING  # the camera's JPEG compression (range)

    def __post_init__(self) -> None:
        for k in ("background_defocus_px", "berry_defocus_px", "motion_blur_px"):
            _check_range(f"synth2.camera.{k}", getattr(self, k), 0)
        _check_range("synth2.camera.jpeg_quality", self.jpeg_quality, 1, 100)


@dataclass
class LightConfig:
    """One illumination level (``synth2.light.<level>``): exposure, white balance, sensor."""

    target_luma: float = MISSING  # the exposure puts the picture's mean Rec.601 luma here
    jitter: float = MISSING  # +- relative spread of the target per picture
    temperature_k: list[float] = MISSING  # colour temperature of the light (range)
    saturation: float = MISSING  # the camera's colour matrix: 1 = neutral, < 1 desaturates
    noise_sigma: float = MISSING  # read noise, grey levels
    shot_noise: float = MISSING  # photon noise, grey levels at full scale

    def __post_init__(self) -> None:
        if not 0 < self.target_luma < 255:
            raise ValueError(f"synth2.light.*.target_luma must be in (0, 255), got {self.target_luma}")
        _check_range("synth2.light.*.temperature_k", self.temperature_k, 1000, 40000)


@dataclass
class Synth2Config:
    """The ``synth2`` section: Dataset-2 rendered from the real StrawDI layouts."""

    seed: int = MISSING
    annotations: str = MISSING  # the StrawDI key-point .zip or folder
    out_dir: str = MISSING
    metrics: str = MISSING
    limit: Optional[int] = MISSING  # first N source images (natural order); None = all
    illuminations: list[str] = MISSING  # levels to render (keys of light)
    workers: int = MISSING  # processes (1 = in this process)
    png_compression: int = MISSING  # zlib level 0-9 (Huffman-only strategy)
    render: RenderConfig = MISSING
    camera: CameraConfig = MISSING
    light: dict[str, LightConfig] = MISSING
