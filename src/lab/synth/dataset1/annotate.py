"""Annotation from the z-buffer: instance masks, polygons, key-points with COCO visibility, boxes, label rows."""

from __future__ import annotations

import numpy as np

from ...camera import project
from ...masks import mask_to_polygons
from ...schema import KEYPOINT_NAMES, RIPENESS_TO_CLASS
from .berry import berry_keypoints_3d
from .placement import Scene

__all__ = ["annotate_scene"]

_KP_TOL_M = 0.003  # a key-point is visible if the first surface on its ray is within 3 mm of it


def annotate_scene(
    scene: Scene, render: dict, depth_mm: np.ndarray, *, min_visible_px: int, min_visible_fraction: float
) -> list[dict]:
    """Per annotated berry: instance mask, polygons, key-points with visibility, box, label row.

    A berry is annotated when its visible mask has >= ``min_visible_px`` pixels and
    >= ``min_visible_fraction`` of its un-occluded flesh. The mask is the berry's flesh
    where the first surface is that flesh or its own calyx/peduncle. Key-point visibility:
    0 outside the image; 2 if, on its pixel or a 4/8-neighbour, the first surface is within
    3 mm of the point (or farther), or is the berry's own calyx/peduncle (a point on the
    silhouette is seen past the edge; the calyx covers the top); else 1. The box is the mask's, grown to every key-point with v > 0.
    """
    W, H = render["z"].shape[1], render["z"].shape[0]
    zf, ids = render["z"].ravel(), render["ids"].ravel()
    out = []
    for k, berry in enumerate(scene.berries):
        base_id = 10 + 3 * k
        fl_idx, _fl_z = render["flesh"][k]
        if fl_idx.size == 0:
            continue
        own = np.isin(ids[fl_idx], (base_id, base_id + 1, base_id + 2))
        vis = fl_idx[own]
        if vis.size < min_visible_px or vis.size < min_visible_fraction * fl_idx.size:
            continue
        mask = np.zeros(H * W, dtype=bool)
        mask[vis] = True
        mask = mask.reshape(H, W)
        polys = mask_to_polygons(mask, min_area=1.0)
        if not polys:
            continue
        kp3 = berry_keypoints_3d(berry)
        names = ["picking_point", "top", "bottom", "grasp_a", "grasp_b"]
        pts = np.stack([kp3[n] for n in names])
        uv = project(scene.camera, pts)
        if uv[3, 0] > uv[4, 0]:  # image-relative: left = smaller x
            pts[[3, 4]] = pts[[4, 3]]
            uv[[3, 4]] = uv[[4, 3]]
        kps, vis_flags = [], []
        for i in range(5):
            x, y = uv[i]
            xi, yi = int(round(x)), int(round(y))
            if not (0 <= xi < W and 0 <= yi < H) or pts[i, 2] <= 0:
                v = 0
            else:
                ys_n = np.clip(np.arange(yi - 1, yi + 2), 0, H - 1)
                xs_n = np.clip(np.arange(xi - 1, xi + 2), 0, W - 1)
                j = (ys_n[:, None] * W + xs_n[None, :]).ravel()
                first_ok = zf[j] >= pts[i, 2] - _KP_TOL_M
                own_acc = np.isin(ids[j], (base_id + 1, base_id + 2))
                v = 2 if (first_ok | own_acc).any() else 1
            kps += [float(x), float(y), float(v)]
            vis_flags.append(v)
        ys, xs = np.nonzero(mask)
        x0, y0, x1, y1 = float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)
        for i in range(5):
            if vis_flags[i] > 0:
                x0, y0 = min(x0, kps[3 * i]), min(y0, kps[3 * i + 1])
                x1, y1 = max(x1, kps[3 * i]), max(y1, kps[3 * i + 1])
        # marked point: projected centroid, moved onto the visible mask if hidden
        cu = project(scene.camera, berry.centroid[None, :])[0]
        cxi, cyi = int(round(cu[0])), int(round(cu[1]))
        if not (0 <= cxi < W and 0 <= cyi < H and mask[cyi, cxi]):
            j = int(np.argmin((xs - cu[0]) ** 2 + (ys - cu[1]) ** 2))
            cu = np.array([float(xs[j]), float(ys[j])])
        dvals = depth_mm[mask]
        dvals = dvals[dvals > 0]
        cls = RIPENESS_TO_CLASS[berry.ripeness]
        label = [berry.berry_id, berry.weight_g, cls, float(vis.size),
                 float(np.median(dvals)) if dvals.size else 0.0, float(cu[0]), float(cu[1])]
        out.append({
            "berry": berry,
            "mask": mask,
            "annotation": {
                "bbox": [x0, y0, x1, y1],
                "bbox_mode": 0,
                "segmentation": polys,
                "category_id": int(cls),
                "keypoints": kps,
                "berry_id": int(berry.berry_id),
            },
            "keypoints_3d": {name: pts[i] for i, name in enumerate(KEYPOINT_NAMES)},
            "label": label,
            "visible_fraction": float(vis.size / fl_idx.size),
        })
    return out
