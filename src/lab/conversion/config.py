"""The schema of params.yaml's ``convert`` section and the stage's three sources."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ..params import MISSING

__all__ = ["ConvertConfig", "sources_from_config"]


# ----------------------------------------------------------------------------- config

@dataclass
class ConvertConfig:
    """Schema of params.yaml's ``convert`` section."""

    seed: int = MISSING  # split draw
    dataset1_root: str = MISSING  # P1 Dataset-1 layout (real: the Dyson folder)
    dataset2_root: str = MISSING  # StrawDI layout: json/ (+ img/), or a StrawDI_Db1 root
    dataset2_images: Optional[str] = MISSING  # None: the images lie under dataset2_root
    sdi_annotations: str = MISSING  # the real imanlab key-point JSONs (.zip or folder)
    sdi_images: str = MISSING  # local StrawDI_Db1 root for those pictures (may be absent)
    out_dir: str = MISSING
    metrics: str = MISSING
    splits: dict[str, float] = MISSING  # {train, val, test} fractions, by picture
    box_margin_px: float = MISSING  # boxes hold [k - m, k + m] of every annotated key-point
    skip_bad: bool = MISSING  # skip and list bad annotation files instead of failing
    n_examples: int = MISSING  # drawn examples per data set


def sources_from_config(cfg: ConvertConfig) -> dict:
    """The stage's three sources for :func:`convert_sources`: Dataset-1, Dataset-2, the real StrawDI test split."""
    return {
        "dataset1": {"format": "dyson", "root": cfg.dataset1_root},
        "dataset2": {"format": "sdi", "root": cfg.dataset2_root, "images": cfg.dataset2_images},
        "sdi_test": {"format": "sdi", "root": cfg.sdi_annotations, "images": cfg.sdi_images},
    }
