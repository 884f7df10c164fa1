"""Painting one berry: flesh by ripeness inside its real polygon, achenes, speculars, calyx, peduncle.

Every painter writes the pixels it lands on into the scene's label maps (``part``, ``inst``:
see :mod:`.occlusion`) and takes an ``allowed`` mask, so nothing is drawn over a berry's
polygon (its visible part) unless the annotation says that part is hidden.
"""

from __future__ import annotations

import cv2
import numpy as np

from ...schema import PLUCKABLE
from .config import FleshStop, RenderConfig
from .occlusion import CALYX, FLESH, PEDUNCLE, keypoint
from .textures import HALF, LIGHT_DIR, hsv_to_rgb, integers, normals, smooth_noise, uniform

__all__ = ["paint_order", "ripeness_albedo", "paint_berry_parts", "paint_flesh"]


def paint_order(annotations: list[dict]) -> list[int]:
    """Indices of ``annotations`` far to near: ascending bottom of the box (``bbox[3]``).

    >>> paint_order([{"bbox": [0, 0, 1, 9]}, {"bbox": [0, 0, 1, 3]}])
    [1, 0]
    """
    return sorted(range(len(annotations)), key=lambda i: (float(annotations[i]["bbox"][3]), i))


def ripeness_albedo(ripeness: np.ndarray, stops: list[FleshStop]) -> np.ndarray:
    """(..., 3) float32 display RGB of the flesh at ``ripeness`` (0 green ... 1 red, clipped):
    the ``stops`` (params ``synth2.render.flesh_stops``) interpolated linearly.

    >>> stops = [FleshStop(0.0, [165.0, 190.0, 72.0]), FleshStop(1.0, [255.0, 70.0, 84.0])]
    >>> ripeness_albedo(np.array([0.0, 0.5, 1.0]), stops).round().tolist()
    [[165.0, 190.0, 72.0], [210.0, 130.0, 78.0], [255.0, 70.0, 84.0]]
    """
    stop_r = np.array([st.ripeness for st in stops], np.float32)
    stop_c = np.array([st.rgb for st in stops], np.float32)
    r = np.clip(np.asarray(ripeness, np.float32), 0, 1)
    return np.stack([np.interp(r, stop_r, stop_c[:, k]) for k in range(3)], -1).astype(np.float32)


def _roi(pts: np.ndarray, pad: float, shape) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) of the box around ``pts`` grown by ``pad``, clipped to ``shape``."""
    h, w = shape
    x0, y0 = np.maximum(np.floor(pts.min(0) - pad).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(pts.max(0) + pad).astype(int) + 1, [w, h])
    return int(x0), int(y0), int(x1), int(y1)


def _paint_peduncle(img, part, inst, i, top, pick, rng, width, allowed) -> None:
    """Thin green stem from the calyx through the picking point, curving on upwards."""
    d = pick - top
    n = float(np.linalg.norm(d))
    if n < 1:
        return
    u = d / n
    ext = n * rng.uniform(0.6, 1.6)
    end = pick + u * ext + np.array([-u[1], u[0]]) * rng.normal(0, 0.25) * ext
    t = np.linspace(0, 1, 12)[:, None]
    ctrl = pick + u * ext * 0.5
    seg2 = (1 - t) ** 2 * pick + 2 * (1 - t) * t * ctrl + t**2 * end
    line = np.vstack([top + (pick - top) * t, seg2[1:]])
    wpx = max(1, int(round(width)))
    x0, y0, x1, y1 = _roi(line, wpx + 3, part.shape)
    if x1 - x0 < 1 or y1 - y0 < 1:
        return
    pts = np.round((line - [x0, y0]) * 4).astype(np.int32)
    col = hsv_to_rgb(rng.uniform(36, 48), rng.uniform(90, 150), rng.uniform(130, 190))
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.polylines(m, [pts], False, 1, wpx + 1, cv2.LINE_8, 2)
    cv2.polylines(m, [pts - np.int32([max(1, wpx // 3) * 4, 0])], False, 2, max(1, wpx // 2), cv2.LINE_8, 2)
    m[~allowed[y0:y1, x0:x1]] = 0
    crop = img[y0:y1, x0:x1]
    crop[m == 1] = col * 0.75
    crop[m == 2] = np.minimum(col * 1.25, 255)
    part[y0:y1, x0:x1][m > 0] = PEDUNCLE
    inst[y0:y1, x0:x1][m > 0] = i


def _paint_calyx(img, part, inst, i, top, axis, size, rng, cfg: RenderConfig, allowed) -> None:
    """Green sepals radiating from ``top``; ``axis`` is the unit vector top -> bottom."""
    n = integers(rng, cfg.sepals)
    base = np.arctan2(-axis[1], -axis[0])  # pointing away from the flesh
    col = hsv_to_rgb(rng.uniform(38, 52), rng.uniform(120, 190), rng.uniform(110, 180))
    x0, y0, x1, y1 = _roi(top[None], 0.45 * size + 2, part.shape)
    if x1 - x0 < 1 or y1 - y0 < 1:
        return
    m = np.zeros((y1 - y0, x1 - x0), np.uint8)
    shades = [0.7]
    for k in range(n):
        ang = base + (k / max(n - 1, 1) - 0.5) * np.deg2rad(rng.uniform(200, 260)) + rng.normal(0, 0.12)
        length = size * rng.uniform(0.22, 0.42)
        wid = length * rng.uniform(0.18, 0.3)
        c, s = np.cos(ang), np.sin(ang)
        local = np.array([[0, -wid * 0.5], [length * 0.45, -wid], [length, 0], [length * 0.45, wid], [0, wid * 0.5]])
        p = np.round((top - [x0, y0] + local @ np.array([[c, s], [-s, c]])) * 4).astype(np.int32)
        cv2.fillPoly(m, [p], k + 2, cv2.LINE_8, 2)
        shades.append(float(rng.uniform(0.75, 1.15)))
    cv2.circle(m, (int(top[0]) - x0, int(top[1]) - y0), max(2, int(size * 0.06)), 1, -1)
    m[~allowed[y0:y1, x0:x1]] = 0
    lut = np.array([[0, 0, 0]] + [col * v for v in shades], np.float32)
    crop = img[y0:y1, x0:x1]
    sel = m > 0
    crop[sel] = lut[m[sel]]
    part[y0:y1, x0:x1][sel] = CALYX
    inst[y0:y1, x0:x1][sel] = i


def _geometry(ann, poly_pts):
    """(top estimate, axis unit vector top -> bottom, length, width) of one berry."""
    top, bottom = keypoint(ann, 1), keypoint(ann, 2)
    top_est = top if top is not None else poly_pts[np.argmin(poly_pts[:, 1])].astype(np.float32)
    if bottom is None:
        bottom = poly_pts[np.argmax(((poly_pts - top_est) ** 2).sum(1))].astype(np.float32)
    axis = bottom - top_est
    length = float(np.linalg.norm(axis))
    axis = axis / length if length > 1 else np.array([0, 1], np.float32)
    normal = np.array([-axis[1], axis[0]], np.float32)
    centre = poly_pts.mean(0)
    width = float(np.ptp((poly_pts - centre) @ normal)) if len(poly_pts) > 2 else 10.0
    return top_est.astype(np.float32), axis.astype(np.float32), max(length, 1.0), max(width, 6.0)


def paint_flesh(img, part, inst, i, ann, poly_pts, visible, body, rng, cfg: RenderConfig) -> None:
    """Flesh by ripeness inside ``visible`` (H, W bool: the berry's polygon), shaded on ``body``.

    ``body`` (H, W bool) is the completed berry (polygon + what lies hidden): the dome and
    its normal map come from it, so an occluded edge is not shaded like a silhouette.
    """
    h, w = part.shape
    x0, y0, bw, bh = cv2.boundingRect(body.astype(np.uint8))
    x1, y1 = x0 + bw, y0 + bh
    m = visible[y0:y1, x0:x1]
    if not m.any():
        return
    top, axis, length, width = _geometry(ann, poly_pts)
    normal = np.array([-axis[1], axis[0]], np.float32)
    dt = cv2.distanceTransform(body[y0:y1, x0:x1].astype(np.uint8), cv2.DIST_L2, 3)
    dtn = dt / (dt.max() + 1e-6)
    dome = np.sqrt(np.clip(1 - (1 - dtn) ** 2, 0, 1)).astype(np.float32)
    nrm = normals(cv2.GaussianBlur(dome, (0, 0), 1.0), 0.5 * max(float(dt.max()), 1.0))
    lam = np.clip(nrm @ LIGHT_DIR, 0, 1)
    spec_base = np.clip(nrm @ HALF, 0, 1)
    X = np.arange(x0, x1, dtype=np.float32)[None, :] - top[0]
    Y = np.arange(y0, y1, dtype=np.float32)[:, None] - top[1]
    a, b = X * axis[0] + Y * axis[1], X * normal[0] + Y * normal[1]
    s = np.clip(a / length, 0, 1)
    ripe = PLUCKABLE == int(ann["category_id"])
    r0 = uniform(rng, cfg.ripeness_pluckable if ripe else cfg.ripeness_unpluckable)
    # ripening runs from the tip up: the shoulders under the calyx are paler (white)
    r = r0 - uniform(rng, cfg.shoulder_paleness) * (1 - s) ** 2 + 0.15 * (s - 0.5) + 0.04 * smooth_noise(rng, m.shape, 8)
    colour = ripeness_albedo(r, cfg.flesh_stops)
    # achenes on a jittered hexagonal lattice, compressed towards the silhouette
    pitch = float(np.clip(cfg.achene_spacing * width, 2.5, 14))
    fore = 0.45 + 0.55 * dome
    qa = (a + 0.25 * pitch * smooth_noise(rng, m.shape, 2 * pitch)) / fore
    qb = b + 0.25 * pitch * smooth_noise(rng, m.shape, 2 * pitch)
    kk = 2 * np.pi / pitch
    f = sum(np.cos(kk * (qa * np.cos(t) + qb * np.sin(t))) for t in (0.0, 2 * np.pi / 3, 4 * np.pi / 3))
    dot = np.clip((f - 2.2) / 0.5, 0, 1)[..., None]
    pit = np.clip((f - 0.9) / 0.9, 0, 1)[..., None] * (1 - dot)
    sun = (0.65 + 0.6 * lam)[..., None]
    ripeness = np.clip(r, 0, 1)[..., None]
    out = colour * sun * (1 - (0.15 + 0.3 * ripeness) * pit)                     # pits, deeper when ripe
    achene = np.float32([215, 190, 80]) * (0.6 + 0.4 * ripeness) + (1 - ripeness) * colour * 0.3
    out = out * (1 - dot) + achene * sun * dot
    # gloss: a broken main highlight and many small speculars on the pit rims
    gloss = 0.5 + 0.5 * float(ripeness.mean())
    spec = gloss * 150 * spec_base ** 50 * np.clip(0.6 + 0.6 * smooth_noise(rng, m.shape, 3), 0, 1)
    dots = np.zeros(m.shape, np.float32)
    n_dots = int(uniform(rng, cfg.n_speculars) * m.sum() / 1000)
    if n_dots:
        yy, xx = np.nonzero(m)
        wgt = spec_base[yy, xx] ** 3 + 0.05
        pick = rng.choice(len(yy), n_dots, p=wgt / wgt.sum())
        dots[yy[pick], xx[pick]] = rng.uniform(400, 900, n_dots) * gloss
        dots = cv2.GaussianBlur(dots, (0, 0), 0.7)
    out = out + (spec + dots)[..., None]
    crop = img[y0:y1, x0:x1]
    crop[m] = out[m]
    part[y0:y1, x0:x1][m] = FLESH
    inst[y0:y1, x0:x1][m] = i


def paint_berry_parts(img, part, inst, i, ann, *, polys_mask, poly_pts, body, allowed, behind: bool,
                       rng, cfg: RenderConfig) -> None:
    """The peduncle and calyx of berry ``i`` (``behind``: the calyx goes behind the flesh)."""
    top, pick = keypoint(ann, 1), keypoint(ann, 0)
    _, axis, _, width = _geometry(ann, poly_pts)
    if pick is not None and top is not None:
        _paint_peduncle(img, part, inst, i, top, pick, rng, np.clip(0.07 * width, *cfg.peduncle_width_px), allowed)
    if top is not None:
        _paint_calyx(img, part, inst, i, top, axis, width, rng, cfg, allowed if behind else allowed | polys_mask)
