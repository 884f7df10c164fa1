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
    sdi_root: str = MISSING  # real StrawDI_Db1 root: <split>/{img,label,json} or <split>.zip per split
    label_min_iou: float = MISSING  # a label-mask level must overlap its JSON polygon at least this much
    label_disagreement: str = MISSING  # below it: polygon (keep the JSON polygon) | drop (the berry) | error
    out_dir: str = MISSING
    metrics: str = MISSING
    splits: dict[str, float] = MISSING  # {train, val, test} fractions, by picture
    box_margin_px: float = MISSING  # boxes hold [k - m, k + m] of every annotated key-point
    skip_bad: bool = MISSING  # skip and list bad annotation files instead of failing
    n_examples: int = MISSING  # drawn examples per data set

    def __post_init__(self):
        from ..datasets import LABEL_DISAGREEMENT_ACTIONS

        if self.label_disagreement not in LABEL_DISAGREEMENT_ACTIONS:
            raise ValueError(f"label_disagreement must be one of {', '.join(LABEL_DISAGREEMENT_ACTIONS)}, "
                             f"got {self.label_disagreement!r}")


def sources_from_config(cfg: ConvertConfig) -> dict:
    """The stage's three sources for :func:`convert_sources`: Dataset-1, Dataset-2 and the real
    StrawDI data set ``sdi`` (every split found under ``sdi_root``)."""
    return {
        "dataset1": {"format": "dyson", "root": cfg.dataset1_root},
        "dataset2": {"format": "sdi", "root": cfg.dataset2_root, "images": cfg.dataset2_images},
        "sdi": {"format": "sdi-root", "root": cfg.sdi_root},
    }
