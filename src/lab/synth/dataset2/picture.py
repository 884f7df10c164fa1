"""One Dataset-2 scene: mulch, the plant's leaves, stems and calyxes, the berries far to near,
then the leaves in front that hide what the annotation marks hidden (:mod:`.occlusion`)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ...geometry import principal_components
from ...masks import segmentation_to_mask
from .berries import paint_berry_parts, paint_flesh, paint_order
from .config import CameraConfig, RenderConfig
from .occlusion import FLESH, LEAF, complete_body, hidden_mask, keypoint
from .textures import draw_foliage, draw_ground, leaf_colour, leaflet, shade_leaf, uniform

__all__ = ["Scene", "render_scene"]


@dataclass
class Scene:
    """A rendered layout under neutral light, before the light and the camera.

    image : (H, W, 3) float32 display RGB (0-255, may exceed 255 in highlights)
    part : (H, W) uint8, what each pixel shows (:data:`lab.synth.dataset2.occlusion.PARTS`)
    inst : (H, W) int16, the berry (index into the record's annotations) or -1
    """

    image: np.ndarray
    part: np.ndarray
    inst: np.ndarray


def _anchors(anns: list[dict]) -> np.ndarray:
    """(N, 2) where the plant is: the berries' picking points and tops (or box tops)."""
    pts = []
    for a in anns:
        p = keypoint(a, 0)
        if p is None:
            p = keypoint(a, 1)
        if p is None:
            x0, y0, x1, _ = (float(v) for v in a["bbox"])
            p = np.array([(x0 + x1) / 2, y0], np.float32)
        pts.append(p)
    return np.array(pts, np.float32).reshape(-1, 2)


def _visible_points(anns: list[dict], shape, radius: float) -> np.ndarray:
    """(H, W) bool: disks of ``radius`` around every key-point marked visible (``v = 2``)."""
    m = np.zeros(shape, np.uint8)
    for a in anns:
        for j in range(5):
            p = keypoint(a, j, min_visibility=2)
            if p is not None:
                cv2.circle(m, (int(round(p[0])), int(round(p[1]))), max(1, int(round(radius))), 1, -1)
    return m.astype(bool)


def _paint_occluder(img, part, inst, need: np.ndarray, allowed: np.ndarray, keep_clear: np.ndarray, rng,
                    cfg: RenderConfig) -> None:
    """A leaf in front, over ``need`` ((H, W) bool, grown by the margin), never over ``allowed``'s
    complement (the berries' polygons): a leaflet laid along the hidden part, plus the part.
    The leaflet stays off ``keep_clear`` (the visible key-points); the hidden part does not."""
    x0, y0, bw, bh = cv2.boundingRect(need.astype(np.uint8))
    ys, xs = np.nonzero(need[y0:y0 + bh, x0:x0 + bw])
    pts = np.stack([xs + x0, ys + y0], 1).astype(np.float32)
    c = pts.mean(0)
    if len(pts) > 2:
        evals, evecs = principal_components(pts - c)
        d = evecs[:, 1]
        spread = 2.2 * np.sqrt(np.maximum(evals, 1.0))
    else:
        d, spread = np.array([1.0, 0.0]), np.array([4.0, 4.0])
    margin = int(np.ceil(cfg.occluder_margin_px))
    grown = cv2.dilate(need.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1,) * 2)).astype(bool)
    ang = float(np.arctan2(d[1], d[0])) + (np.pi if rng.random() < 0.5 else 0.0)
    length = 2.2 * spread[1] + 2 * margin + rng.uniform(10, 40)
    width = max(2.0 * spread[0] + 2 * margin, 0.45 * length)
    base = c - np.array([np.cos(ang), np.sin(ang)]) * length * rng.uniform(0.45, 0.6)
    outline = leaflet(base, ang, length, width, int(rng.integers(12, 20)), rng)
    m8 = np.zeros(need.shape, np.uint8)
    cv2.fillPoly(m8, [np.round(outline * 4).astype(np.int32)], 1, cv2.LINE_8, 2)
    mask = ((m8.astype(bool) & ~keep_clear) | grown) & allowed
    shade_leaf(img, mask, base, ang, leaf_colour(rng, cfg), rng, cfg)
    part[mask], inst[mask] = LEAF, -1


def render_scene(record: dict, *, rng: np.random.Generator, render: RenderConfig, camera: CameraConfig) -> Scene:
    """Render one annotated StrawDI layout under neutral light, with its label maps.

    Parameters
    ----------
    record : dict
        A StrawDI dataset dict (``height``, ``width``, ``annotations`` with polygons,
        boxes, key-points in pixels with visibility).
    rng : numpy Generator
        The only source of randomness.
    render, camera : ``synth2.render`` and ``synth2.camera`` of params.yaml (the camera's
        background defocus applies here: the mulch and back leaves lie farther than the berries).

    Returns a :class:`Scene` of ``record``'s size. Each berry's flesh fills exactly its
    polygon less the polygons of nearer berries; what its completed body and its occluded
    key-points need hidden lies under a leaf, its own flesh or a neighbour.
    """
    h, w = int(record["height"]), int(record["width"])
    anns = record["annotations"]
    img = draw_ground(rng, render, (h, w))
    part = np.zeros((h, w), np.uint8)
    inst = np.full((h, w), -1, np.int16)
    leaves = draw_foliage(img, rng, render, _anchors(anns))
    part[leaves] = LEAF
    sigma = uniform(rng, camera.background_defocus_px)
    if sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    polys = [segmentation_to_mask(a["segmentation"], h, w).astype(bool) for a in anns]
    bodies = [complete_body(a, (h, w)) | p for a, p in zip(anns, polys)]
    union = np.zeros((h, w), bool)
    for p in polys:
        union |= p
    free = ~union
    pts = [np.vstack([np.asarray(q, np.float64).reshape(-1, 2) for q in a["segmentation"]]) for a in anns]
    order = paint_order(anns)
    # stems, and the calyxes whose top is hidden behind the berry's own flesh, go first
    behind = [a["keypoints"][5] == 1 and polys[i][min(max(int(round(a["keypoints"][4])), 0), h - 1),
                                                  min(max(int(round(a["keypoints"][3])), 0), w - 1)]
              for i, a in enumerate(anns)]
    for i in (i for i in order if behind[i]):
        paint_berry_parts(img, part, inst, i, anns[i], polys_mask=polys[i], poly_pts=pts[i], body=bodies[i],
                           allowed=free, behind=True, rng=rng, cfg=render)
    for i in order:
        paint_flesh(img, part, inst, i, anns[i], pts[i], polys[i], bodies[i], rng, render)
    for i in order:
        if not behind[i]:
            visible = (part == FLESH) & (inst == i)
            paint_berry_parts(img, part, inst, i, anns[i], polys_mask=visible, poly_pts=pts[i], body=bodies[i],
                               allowed=free, behind=False, rng=rng, cfg=render)
    # the leaves in front: over every hidden part, never over a polygon, off the visible key-points
    keep_clear = _visible_points(anns, (h, w), render.hidden_point_radius_px)
    for i in order:
        need = hidden_mask(anns[i], bodies[i], polys[i], union, radius=render.hidden_point_radius_px)
        if need.any():
            _paint_occluder(img, part, inst, need, free, keep_clear, rng, render)
    return Scene(image=img, part=part, inst=inst)
