"""Schema of ``params.yaml``'s ``synth2`` section (the values live in params.yaml only)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ..params import MISSING

__all__ = ["RenderConfig", "LightConfig", "Synth2Config"]


@dataclass
class RenderConfig:
    """How a scene is painted (``synth2.render``)."""

    n_leaves: list[int] = MISSING  # trifoliate leaves per picture (inclusive range)
    leaf_length_px: list[float] = MISSING  # leaflet length range
    soil_fraction: list[float] = MISSING  # width of the soil strip / picture width, range
    dust_density: float = MISSING  # fraction of mulch pixels with a dust speck
    n_drops: list[int] = MISSING  # water drops on the mulch (inclusive range)
    unpluckable_shades: dict[str, float] = MISSING  # {green, white, blush}: relative frequency
    achene_spacing: float = MISSING  # achene lattice pitch / berry width
    sepals: list[int] = MISSING  # sepals per calyx (inclusive range)
    peduncle_width_px: list[float] = MISSING  # clip range of the stem width


@dataclass
class LightConfig:
    """One illumination level (``synth2.light.<level>``)."""

    gain: float = MISSING  # linear exposure
    gamma: float = MISSING  # applied to [0, 1] values before the gain
    temperature_k: float = MISSING  # white balance of the light
    noise_sigma: float = MISSING  # read noise, grey levels
    shot_noise: float = MISSING  # photon noise, grey levels at full scale
    jitter: float = MISSING  # +- relative gain per image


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
    light: dict[str, LightConfig] = MISSING

