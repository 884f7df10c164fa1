"""One Dataset-2 scene: ground, foliage, then the berries far to near."""

from __future__ import annotations

import numpy as np

from .berries import _paint_berry, paint_order
from .config import RenderConfig
from .textures import _draw_foliage, _draw_ground

__all__ = ["render_scene"]


def render_scene(record: dict, *, rng: np.random.Generator, render: RenderConfig) -> np.ndarray:
    """Render one annotated StrawDI layout under neutral light.

    Parameters
    ----------
    record : dict
        A StrawDI dataset dict (``height``, ``width``, ``annotations`` with polygons,
        boxes, key-points in pixels).
    rng : numpy Generator
        The only source of randomness.
    render : RenderConfig
        ``synth2.render`` of params.yaml.

    Returns
    -------
    (H, W, 3) uint8 RGB picture, H = ``record["height"]``, W = ``record["width"]``.
    """
    shape = (int(record["height"]), int(record["width"]))
    img = _draw_ground(rng, render, shape)
    _draw_foliage(img, rng, render)
    anns = record["annotations"]
    for i in paint_order(anns):
        _paint_berry(img, anns[i], rng, render)
    return np.clip(img, 0, 255).astype(np.uint8)

