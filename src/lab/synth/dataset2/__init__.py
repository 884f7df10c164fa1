"""Semi-synthetic Dataset-2: pictures rendered from the real StrawDI key-point layouts.

The StrawDI_Db1 images behind P1's Dataset-2 cannot be fetched here, but their key-point
annotations can (``data/raw/sdi_keypoints/test.zip``, CC-BY-NC-SA, Tafuro et al., ICRA
2022; see the README there). For every annotated image this package paints an RGB
picture of the source's size in which

* every berry's flesh fills exactly its **real** polygon(s), its visible part, coloured on a
  ripeness continuum (green -> white -> blush -> red; *pluckable*, category 0, near ripe,
  *unpluckable*, category 1, from green to blushing) with achenes in pits and many small
  speculars, shaded from the normal map of its completed body;
* **occlusion comes from the annotation** (:mod:`.occlusion`): what the polygon leaves out of
  the completed body, and every key-point marked occluded (``v = 1``), lies under a leaf in
  front, a neighbouring berry or the berry's own flesh; the label maps of the
  :class:`~.picture.Scene` record what each pixel shows, so this is checked, not assumed;
* its calyx sits on the real ``top`` key-point (behind the flesh when that is hidden inside
  the polygon) and its peduncle runs from the calyx through the real picking point;
* the background is grey specular plastic mulch and the plant's own leaves;

and shoots it at three illumination levels (normal, low, high: the conditions of P2's
Table 5) with an exposure that hits each level's mean luma, white balance, defocus by
depth, motion blur, sensor noise and JPEG (:mod:`.illumination`). :mod:`.realism` measures
the domain gap against real StrawDI photos (:data:`REAL_STRAWDI_PHOTOS`).

Modules: :mod:`.config` (the ``synth2`` schema), :mod:`.textures` (mulch, leaves),
:mod:`.berries` (one berry), :mod:`.occlusion` (hidden parts, label maps), :mod:`.picture`
(one picture), :mod:`.illumination` (light and camera), :mod:`.realism` (the domain gap),
:mod:`.synthesize` (reading the annotations through :mod:`lab.datasets`, writing the data
set, the stage's summary). Reading the annotations is :mod:`lab.datasets`' job; drawing
them is :mod:`lab.draw`'s.

Key-points with visibility 0 (not annotated; 324 of the 1,132 berries have none) draw
no part: a berry without an annotated top gets no calyx, one without a picking point
no peduncle. The annotations are copied unchanged into the output JSON.
"""

from __future__ import annotations

from .berries import paint_order, ripeness_albedo
from .config import CameraConfig, FleshStop, LightConfig, RenderConfig, Synth2Config
from .illumination import ILLUMINATIONS, apply_illumination, exposure_gain, expose, kelvin_to_rgb, mean_brightness
from .occlusion import PARTS, complete_body, keypoints_drawn_visible, occluder_coverage
from .picture import Scene, render_scene
from .realism import (GAP_TARGETS, REAL_STRAWDI_PHOTOS, domain_gap_table, picture_statistics, pool_statistics,
                      realism_summary)
from .synthesize import ATTRIBUTION, dataset2_summary, read_sdi_annotations, render_source, synthesize_dataset2
from .report import (Examples, annotated_picture, check_dataset2, closeups, load_picture, luma_histograms,
                     occluded_keypoints, per_light_table, pick_examples, source_table, source_visibility)

__all__ = [
    "ILLUMINATIONS",
    "ATTRIBUTION",
    "RenderConfig",
    "FleshStop",
    "CameraConfig",
    "LightConfig",
    "Synth2Config",
    "read_sdi_annotations",
    "paint_order",
    "ripeness_albedo",
    "Scene",
    "render_scene",
    "PARTS",
    "complete_body",
    "keypoints_drawn_visible",
    "occluder_coverage",
    "apply_illumination",
    "expose",
    "exposure_gain",
    "kelvin_to_rgb",
    "mean_brightness",
    "REAL_STRAWDI_PHOTOS",
    "GAP_TARGETS",
    "picture_statistics",
    "pool_statistics",
    "domain_gap_table",
    "realism_summary",
    "render_source",
    "synthesize_dataset2",
    "dataset2_summary",
    # the notebook's tables, pictures and checks
    "source_table",
    "source_visibility",
    "per_light_table",
    "Examples",
    "pick_examples",
    "load_picture",
    "annotated_picture",
    "closeups",
    "occluded_keypoints",
    "luma_histograms",
    "check_dataset2",
]
