"""Semi-synthetic Dataset-2: pictures rendered from the real StrawDI key-point layouts.

The StrawDI_Db1 images behind P1's Dataset-2 cannot be fetched here, but their key-point
annotations can (``data/raw/sdi_keypoints/test.zip``, CC-BY-NC-SA, Tafuro et al., ICRA
2022; see the README there). For every annotated image this package paints an RGB
picture of the source's size in which

* every berry fills its **real** polygon(s): *pluckable* (category 0) glossy red with
  achenes in pits and specular highlights, *unpluckable* (category 1) pale green / white
  with raised achenes (a few semi-ripe ones with a red blush), the shade drawn per berry;
* its calyx (green sepals) sits on the real ``top`` key-point and its peduncle (a thin
  green stem) runs from the calyx through the real picking point and on upwards;
* the background is large serrated trifoliate leaves over black plastic mulch (folds,
  sheen, dust, water drops) with a strip of soil;
* berries are painted far to near (ascending bottom of the box: the camera looks slightly
  down, so lower in the picture means nearer), so the real occlusions stay consistent;

and writes it at three illumination levels (normal, low, high: the conditions of P2's
Table 5) as gamma / gain / colour temperature / sensor noise from ``params.yaml``.

Modules: :mod:`.config` (the ``synth2`` schema), :mod:`.textures` (leaves, mulch, soil),
:mod:`.berries` (one berry), :mod:`.scene` (one picture), :mod:`.illumination` (the
lights), :mod:`.dataset` (reading the annotations through :mod:`lab.datasets`, writing
the data set, the stage's summary). Reading the annotations is :mod:`lab.datasets`' job;
drawing them is :mod:`lab.draw`'s.

Key-points with visibility 0 (not annotated; 324 of the 1,132 berries have none) draw
no part: a berry without an annotated top gets no calyx, one without a picking point
no peduncle. The annotations are copied unchanged into the output JSON.
"""

from __future__ import annotations

from .berries import paint_order
from .config import LightConfig, RenderConfig, Synth2Config
from .dataset import ATTRIBUTION, dataset2_summary, read_sdi_annotations, synthesize_dataset2
from .illumination import ILLUMINATIONS, apply_illumination, kelvin_to_rgb, mean_brightness
from .scene import render_scene

__all__ = [
    "ILLUMINATIONS",
    "ATTRIBUTION",
    "RenderConfig",
    "LightConfig",
    "Synth2Config",
    "read_sdi_annotations",
    "paint_order",
    "render_scene",
    "apply_illumination",
    "kelvin_to_rgb",
    "mean_brightness",
    "synthesize_dataset2",
    "dataset2_summary",
]
