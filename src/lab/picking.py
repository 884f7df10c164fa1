"""Picking geometry of one detected strawberry (P1): picking point, approach axis, grasp points.

Pure functions on a predicted instance -- its five key-points (order of
:data:`lab.schema.KEYPOINT_NAMES`: picking_point, top, bottom, left_grasp, right_grasp),
optionally its mask -- and an aligned depth map with its camera. Everything 3-D is in the
camera frame (x right, y down, z forward), metres. Back-projection, depth sampling and the
PCA axis are the lab's one implementation each (:func:`lab.camera.backproject_depth`,
:func:`lab.camera.backproject_mask`, :func:`lab.camera.depth_at`, :func:`lab.geometry.principal_axis`).

The picking point lies on the thin peduncle, where depth sensors often return a hole or,
worse, the background behind it (mulch tens of cm further away). :func:`picking_point_3d`
-- the one rule the detection evaluation and the robot loop share -- keeps only the window
pixels inside the berry's own depth range (robust quantiles of its mask cloud, else of its
box) widened by a margin of ``margin_ratio`` berry lengths (the peduncle lies within a berry
length of the berry's top); with none left the depth comes from the berry (its top
key-point's window, else the near surface of its mask / box), and the result says which
(``depth_source``). When the
picking point itself was not seen (key-point score below the threshold) it is
estimated from the top key-point and the approach axis, and the result says so
(``picking_visible`` False, ``picking_estimated`` True).

>>> import numpy as np
>>> from lab.camera import CameraModel
>>> cam = CameraModel(K=np.array([[500.0, 0, 50], [0, 500.0, 50], [0, 0, 1]]), dist=np.zeros(5), image_size=(100, 100))
>>> kp = np.array([[50, 20, 1.0], [50, 30, 1.0], [50, 70, 1.0], [40, 50, 1.0], [60, 50, 1.0]])
>>> g = picking_geometry(kp, depth=np.full((100, 100), 400, np.uint16), camera=cam,
...                      score_thresh=0.05, half_window=2, offset_ratio=0.25)
>>> np.round(g["picking_xyz"], 3).tolist(), g["axis_xyz"]
([0.0, -0.024, 0.4], [0.0, 1.0, 0.0])
"""

from __future__ import annotations

import numpy as np

from .camera import CameraModel, backproject_depth, backproject_mask, depth_at, depth_window
from .geometry import principal_axis, unit
from .schema import KEYPOINT_NAMES

__all__ = [
    "axis_from_keypoints",
    "estimate_picking_pixel",
    "picking_geometry",
    "picking_point_3d",
    "berry_depth_range",
    "angle_between_deg",
]

_IDX = {name: i for i, name in enumerate(KEYPOINT_NAMES)}
_PICK, _TOP, _BOTTOM, _LEFT, _RIGHT = (_IDX[n] for n in KEYPOINT_NAMES)


def axis_from_keypoints(top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
    """Unit approach axis pointing from ``top`` to ``bottom`` (2-D pixels or 3-D metres).

    >>> axis_from_keypoints(np.array([0.0, 0.0]), np.array([0.0, 2.0])).tolist()
    [0.0, 1.0]
    """
    return unit(np.asarray(bottom, dtype=float) - np.asarray(top, dtype=float))


def estimate_picking_pixel(top: np.ndarray, axis: np.ndarray, *, length_px: float, offset_ratio: float) -> np.ndarray:
    """Picking point estimated on the peduncle: ``offset_ratio * length_px`` above ``top``
    against the top->bottom ``axis`` (pixels).

    >>> estimate_picking_pixel(np.array([10.0, 20.0]), np.array([0.0, 1.0]), length_px=40, offset_ratio=0.25).tolist()
    [10.0, 10.0]
    """
    return np.asarray(top, dtype=float) - offset_ratio * float(length_px) * np.asarray(axis, dtype=float)


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two direction vectors, degrees in [0, 180] (NaN if either is degenerate).

    >>> round(angle_between_deg(np.array([1.0, 0]), np.array([0, 1.0])), 6)
    90.0
    """
    a, b = unit(np.asarray(a, dtype=float)), unit(np.asarray(b, dtype=float))
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return float("nan")
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def _mask_pixels(mask: np.ndarray) -> np.ndarray:
    vs, us = np.nonzero(mask)
    return np.stack([us, vs], axis=1).astype(float)


def berry_depth_range(depth, *, camera: CameraModel, mask=None, box=None, quantiles, length_px: float = float("nan"),
                      depth_scale: float = 0.001) -> dict | None:
    """A berry's own depth range from its pixels: ``{"near", "far", "length_m", "n", "region"}``.

    depth : (H, W) uint16 mm (0 = hole); mask : (H, W) bool (the berry's pixels; preferred), else
    box : [x0, y0, x1, y1] pixels. Either way only the depths within one berry length of the
    region's median are kept (a box always holds background, a predicted mask often spills onto it). quantiles : (lo, hi) in [0, 1], the robust near / far
    ends of the valid depths (m). length_px : the berry's length in the image (top -> bottom),
    NaN: the mask's / box's longer side; ``length_m`` = length_px x median depth / fx. None without
    a region or without valid depth in it.

    >>> cam = CameraModel(K=np.array([[500.0, 0, 5], [0, 500.0, 5], [0, 0, 1]]), dist=np.zeros(5), image_size=(10, 10))
    >>> d = np.full((10, 10), 2000, np.uint16); d[2:8, 3:7] = 400
    >>> r = berry_depth_range(d, camera=cam, box=[3, 2, 7, 8], quantiles=(0.1, 0.9))
    >>> r["near"], r["far"], r["region"], round(r["length_m"], 4)
    (0.4, 0.4, 'box', 0.0048)
    """
    depth = np.asarray(depth)
    h, w = depth.shape[:2]
    if mask is not None and np.any(mask):
        m = np.asarray(mask, dtype=bool)
        vs, us = np.nonzero(m)
        side = float(max(us.max() - us.min(), vs.max() - vs.min()) + 1)
        z = depth[m & (depth > 0)].astype(float) * depth_scale
        region = "mask"
    elif box is not None and np.all(np.isfinite(np.asarray(box, dtype=float))):
        x0, y0, x1, y1 = (float(b) for b in box)
        i0, j0 = max(int(np.floor(x0)), 0), max(int(np.floor(y0)), 0)
        i1, j1 = min(int(np.ceil(x1)), w), min(int(np.ceil(y1)), h)
        patch = depth[j0:j1, i0:i1].astype(float) * depth_scale
        z = patch[patch > 0]
        side = max(x1 - x0, y1 - y0)
        region = "box"
    else:
        return None
    z = z[np.isfinite(z)]
    if not z.size:
        return None
    length_px = float(length_px) if np.isfinite(length_px) and length_px > 0 else side
    length_m = length_px * float(np.median(z)) / camera.fx
    # the berry is the compact depth blob around the region's median: a box always holds background,
    # and a predicted mask often spills onto the mulch or a leaf behind (or in front of) the berry
    kept = z[np.abs(z - np.median(z)) <= length_m]
    if 2 * kept.size < z.size:
        # the median lies between surfaces (a mask straddling the berry and a leaf / the mulch): the near one
        kept = _near_surface(z, gap_m=length_m, min_share=_MIN_SURFACE_SHARE)
        if kept is None:
            return None
        length_m = length_px * float(np.median(kept)) / camera.fx
    if not kept.size:
        return None
    lo, hi = np.quantile(kept, [float(quantiles[0]), float(quantiles[1])])
    return {"near": float(lo), "far": float(hi), "length_m": float(length_m), "n": int(kept.size), "region": region}


#: a depth surface of a straddling region counts (is taken as the berry's) with at least this share of its pixels
_MIN_SURFACE_SHARE = 0.2


def _near_surface(z: np.ndarray, *, gap_m: float, min_share: float) -> np.ndarray | None:
    """The nearest depth surface of ``z`` (m) holding at least ``min_share`` of its values: ``z`` sorted and
    split where consecutive depths are more than ``gap_m`` apart; None when no surface is that large.

    >>> _near_surface(np.array([0.95, 0.40, 0.41, 0.96, 0.001]), gap_m=0.03, min_share=0.3).tolist()   # 1 mm: a stray pixel
    [0.4, 0.41]
    """
    zs = np.sort(np.asarray(z, dtype=float))
    if not zs.size:
        return None
    for part in np.split(zs, np.nonzero(np.diff(zs) > gap_m)[0] + 1):
        if part.size >= min_share * zs.size:
            return part
    return None


def picking_point_3d(picking_px, *, depth, camera: CameraModel, mask=None, box=None, top_px=None,
                     length_px: float = float("nan"), half_window: int, margin_ratio: float, quantiles,
                     axis_offset_ratio: float, min_valid_px: int = 1, depth_range_m=None,
                     depth_scale: float = 0.001) -> dict:
    """The 3-D picking point of one berry, its depth consistent with the berry -- the one rule of
    the detection evaluation and the robot loop.

    picking_px : (u, v) pixels; depth : (H, W) uint16 mm (0 = hole); mask / box ([x0, y0, x1, y1])
    / top_px (the top key-point, (u, v)): what is known of the berry (any may be None).
    Steps: the berry's range ``[near - margin, far + margin]`` (:func:`berry_depth_range`, margin
    = ``margin_ratio`` x the berry's length in m), intersected with ``depth_range_m`` (the
    sensor's); the picking window's (:func:`lab.camera.depth_window`, ``half_window``) pixels
    inside it give the depth when at least ``min_valid_px`` remain (``depth_source``
    "picking_point"); else the berry's: its near surface plus ``axis_offset_ratio`` x its length
    (the peduncle leaves the berry on its axis, behind the visible surface; "mask" / "box"); else,
    Without a berry region (no mask, no box) the window is used as is, else the top key-point's window
    ("top"). A berry region without valid depth of its own (a berry of holes in front of the mulch) is
    rejected: no point (``xyz`` None) and a ``reason``, never the window's background depth.

    Returns {"xyz": [x, y, z] m or None, "depth_source", "depth_px" (valid pixels behind the
    depth), "window_z" (the unfiltered window median, m, NaN: none), "window_px",
    "rejected" (the window had depth but none of it on the berry), "range_m" [lo, hi] or None,
    "reason" (None, or why there is no point: a string the robot logs and the evaluation counts)}.

    >>> cam = CameraModel(K=np.array([[500.0, 0, 50], [0, 500.0, 50], [0, 0, 1]]), dist=np.zeros(5), image_size=(100, 100))
    >>> d = np.full((100, 100), 1500, np.uint16); d[30:70, 40:60] = 400   # berry at 0.4 m over mulch at 1.5 m
    >>> m = d == 400
    >>> r = picking_point_3d((50, 20), depth=d, camera=cam, mask=m, top_px=(50, 31), half_window=2,
    ...                      margin_ratio=1.0, quantiles=(0.1, 0.9), axis_offset_ratio=0.25)
    >>> r["depth_source"], r["rejected"], round(r["xyz"][2], 4), r["window_z"]   # 0.4 m + 0.25 x 40 px x 0.4 m / 500 px
    ('mask', True, 0.408, 1.5)
    """
    depth = np.asarray(depth)
    window_z, window_n = depth_window(depth, picking_px, half_window=half_window, depth_range_m=depth_range_m,
                                      depth_scale=depth_scale)
    berry = berry_depth_range(depth, camera=camera, mask=mask, box=box, quantiles=quantiles, length_px=length_px,
                              depth_scale=depth_scale)
    need = max(int(min_valid_px), 1)
    out = {"xyz": None, "depth_source": None, "depth_px": 0, "window_z": window_z, "window_px": window_n,
           "rejected": False, "range_m": None, "reason": None}
    region = _region_of(mask, box)
    if berry is None:
        z, n, source = window_z, window_n, "picking_point"
    else:
        margin = float(margin_ratio) * berry["length_m"]
        lo, hi = berry["near"] - margin, berry["far"] + margin
        if depth_range_m is not None:
            lo, hi = max(lo, float(depth_range_m[0])), min(hi, float(depth_range_m[1]))
        out["range_m"] = [lo, hi]
        z, n = depth_window(depth, picking_px, half_window=half_window, depth_range_m=(lo, hi), depth_scale=depth_scale)
        source = "picking_point"
        if n < need:
            out["rejected"] = window_n >= need
            z = berry["near"] + float(axis_offset_ratio) * berry["length_m"]
            n, source = berry["n"], berry["region"]
    if n < need and top_px is not None and berry is None:
        z, n = depth_window(depth, top_px, half_window=half_window, depth_range_m=depth_range_m,
                            depth_scale=depth_scale)
        source = "top"
    if berry is None and region is not None and n >= need and np.isfinite(z):
        # the berry has no depth of its own: a window at the depth of what surrounds the berry is that (the mulch)
        bg, side = _surrounding_depth(depth, mask=mask if region == "mask" else None, box=box, picking_px=picking_px,
                                      half_window=half_window, depth_scale=depth_scale)
        length_px = float(length_px) if np.isfinite(length_px) and length_px > 0 else side
        if bg is not None and abs(z - bg) <= length_px * z / camera.fx:
            out["depth_px"] = int(n)
            out["reason"] = (f"no valid depth on the berry's {region}; the {'top key-point' if source == 'top' else 'picking'}"
                             f" window's {z:.3f} m is the background's around it ({bg:.3f} m)")
            return out
    if n < need or not np.isfinite(z):
        out["depth_px"] = int(n)
        out["reason"] = (f"no valid depth at the picking point {_uv(picking_px)}" if n == 0 else
                         f"depth from {n} pixels at the picking point {_uv(picking_px)}, fewer than min_valid_px {need}")
        return out
    out["xyz"] = backproject_depth(camera, np.asarray(picking_px, dtype=float)[None], np.array([z]))[0].tolist()
    out["depth_source"], out["depth_px"] = source, int(n)
    return out


def _region_of(mask, box) -> str | None:
    """Which berry region :func:`berry_depth_range` reads: "mask" (a non-empty one), else "box" (a finite one), else None."""
    if mask is not None and np.any(mask):
        return "mask"
    if box is not None and np.all(np.isfinite(np.asarray(box, dtype=float))):
        return "box"
    return None


def _surrounding_depth(depth, *, mask, box, picking_px, half_window: int, depth_scale: float) -> tuple:
    """(median depth m of what surrounds a berry region, or None; the region's longer side px): the pixels within
    one side of the region's bounding box, outside the region (``mask``, else ``box``) and the picking window;
    None unless at least half of them hold valid depth (a background surface, not scattered returns)."""
    depth = np.asarray(depth)
    h, w = depth.shape[:2]
    if mask is not None:
        vs, us = np.nonzero(mask)
        x0, y0, x1, y1 = us.min(), vs.min(), us.max() + 1, vs.max() + 1
        inside = np.asarray(mask, dtype=bool)
    else:
        x0, y0 = (max(int(np.floor(float(b))), 0) for b in box[:2])
        x1, y1 = min(int(np.ceil(float(box[2]))), w), min(int(np.ceil(float(box[3]))), h)
        inside = np.zeros((h, w), bool)
        inside[y0:y1, x0:x1] = True
    side = float(max(x1 - x0, y1 - y0))
    pad = int(np.ceil(side))
    ring = np.zeros((h, w), bool)
    ring[max(y0 - pad, 0):y1 + pad, max(x0 - pad, 0):x1 + pad] = True
    ring &= ~inside
    u, v = (int(round(float(a))) for a in np.asarray(picking_px, dtype=float)[:2])
    ring[max(v - half_window, 0):max(v + half_window + 1, 0), max(u - half_window, 0):max(u + half_window + 1, 0)] = False
    z = depth[ring].astype(float)
    if not z.size or np.count_nonzero(z > 0) < 0.5 * z.size:
        return None, side
    return float(np.median(z[z > 0])) * depth_scale, side


def _berry_top(mask, box) -> tuple | None:
    """(the berry's top (u, v) pixels, "mask_top" / "box_top"): the mean column of the mask's top row, else the
    box's top-edge midpoint; None without either.

    >>> _berry_top(None, [10, 20, 30, 60])
    (array([20., 20.]), 'box_top')
    """
    if mask is not None and np.any(mask):
        vs, us = np.nonzero(mask)
        v0 = vs.min()
        return np.array([float(us[vs == v0].mean()), float(v0)]), "mask_top"
    if box is not None and np.all(np.isfinite(np.asarray(box, dtype=float))):
        x0, y0, x1, _ = (float(b) for b in box)
        return np.array([(x0 + x1) / 2, y0]), "box_top"
    return None


def _uv(px) -> tuple:
    return tuple(round(float(a), 1) for a in np.asarray(px, dtype=float)[:2])


def picking_geometry(
    keypoints: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    box=None,
    depth: np.ndarray | None = None,
    camera: CameraModel | None = None,
    score_thresh: float,
    half_window: int,
    offset_ratio: float,
    depth_rule: dict | None = None,
    top_fallback_thresh: float | None = None,
    estimate_unseen: bool = True,
) -> dict:
    """Picking point, approach axis and grasp points of one instance.

    keypoints : (5, 3) array (x, y, score-or-visibility) in the order of
    ``lab.schema.KEYPOINT_NAMES``; a key-point counts as seen when its third value is
    > ``score_thresh`` (for ground truth use v: 0 unseen, 1 occluded, 2 visible).
    mask : (H, W) bool (optional); depth : (H, W) aligned depth, uint16 mm; camera : its
    :class:`~lab.camera.CameraModel`. Without depth/camera only the 2-D part is filled and the
    3-D fields are None. half_window : depth of a key-point is the median of a
    (2 half_window + 1)^2 window (:func:`lab.camera.depth_at`); offset_ratio : see
    :func:`estimate_picking_pixel`. depth_rule : ``{"margin_ratio", "quantiles",
    "axis_offset_ratio"}`` (``detection.picking``): the picking point's depth by
    :func:`picking_point_3d` (the window only where it lies on the berry), with its gates where the
    dict holds them (``min_valid_px``, ``depth_range_m``): the rule's point or none (``depth_reason``
    says why), never another fallback; None: the window, else the mask median, else the top key-point.
    box : [x0, y0, x1, y1] pixels (optional): the berry's region for the rule where the mask is missing.
    top_fallback_thresh : the key-point score gate of the picking pixel (None: off, the rule as before): a
    picking key-point scoring at most this is replaced by the berry's top -- the mask's top (the mean column of
    its top row), else the box's top-edge midpoint (the StrawDI annotations' picking point), else the usual
    top + axis estimate; ``picking_source`` says which.
    estimate_unseen : an unseen picking key-point (score at most ``score_thresh``) is replaced by the top + axis
    estimate (True), or kept where the heat-map puts it (False: ``detection.picking.estimate_unseen``, chosen on
    val); ``picking_visible`` is False either way.

    Returns a dict of plain values:
    ``picking_px`` [u, v]; ``picking_visible`` (bool); ``picking_estimated`` (bool: the
    pixel came from top + axis, or the berry's top); ``picking_source`` "keypoint" / "estimated" /
    "mask_top" / "box_top"; ``axis_px`` unit top->bottom in the image;
    ``axis_source`` "keypoints" or "pca"; ``picking_xyz`` [x, y, z] m; ``depth_source``
    "picking_point" / "mask" / "top" / None; ``depth_reason`` (the rule's ``reason``: why no
    ``picking_xyz``; None); ``axis_xyz`` unit 3-D; ``grasp_xyz``
    [[x, y, z] left, [x, y, z] right] (None where depth is missing).
    """
    kp = np.asarray(keypoints, dtype=float).reshape(len(KEYPOINT_NAMES), 3)
    seen = kp[:, 2] > score_thresh
    xy = kp[:, :2]

    # --- approach axis in the image: top->bottom key-points, else PCA of the mask
    axis_px = None
    axis_source = None
    if seen[_TOP] and seen[_BOTTOM] and np.linalg.norm(xy[_BOTTOM] - xy[_TOP]) > 0:
        axis_px = axis_from_keypoints(xy[_TOP], xy[_BOTTOM])
        axis_source = "keypoints"
        length_px = float(np.linalg.norm(xy[_BOTTOM] - xy[_TOP]))
    elif mask is not None and np.count_nonzero(mask) >= 3:
        pts = _mask_pixels(mask)
        axis_px, _ = principal_axis(pts)
        axis_source = "pca"
        proj = (pts - pts.mean(axis=0)) @ axis_px
        length_px = float(proj.max() - proj.min())
    else:
        length_px = float("nan")

    # --- picking point in the image
    picking_visible = bool(seen[_PICK])
    picking_estimated = False
    if picking_visible:
        picking_px = xy[_PICK].copy()
    elif estimate_unseen and axis_px is not None and (seen[_TOP] or mask is not None):
        if seen[_TOP]:
            top = xy[_TOP]
        else:  # the mask point furthest against the axis
            pts = _mask_pixels(mask)
            top = pts[np.argmin(pts @ axis_px)]
        picking_px = estimate_picking_pixel(top, axis_px, length_px=length_px, offset_ratio=offset_ratio)
        picking_estimated = True
    else:
        picking_px = xy[_PICK].copy()  # best we have; flagged as not visible
    picking_source = "estimated" if picking_estimated else "keypoint"
    if top_fallback_thresh is not None and not kp[_PICK, 2] > top_fallback_thresh:
        berry_top = _berry_top(mask, box)
        if berry_top is not None:
            picking_px, picking_source = berry_top
            picking_visible, picking_estimated = False, True
    out = {
        "picking_px": picking_px.tolist(),
        "picking_source": picking_source,
        "picking_visible": picking_visible,
        "picking_estimated": picking_estimated,
        "axis_px": None if axis_px is None else axis_px.tolist(),
        "axis_source": axis_source,
        "picking_xyz": None,
        "depth_source": None,
        "depth_reason": None,
        "axis_xyz": None,
        "grasp_xyz": None,
    }
    if depth is None or camera is None:
        return out

    depth = np.asarray(depth)

    def z_at(uv) -> float:
        return depth_at(depth, uv, half_window=half_window)

    def xyz(uv, z) -> list:
        return backproject_depth(camera, np.asarray(uv, dtype=float)[None], np.array([z]))[0].tolist()

    # --- depth of the picking point: its own window, else the berry (mask median), else top
    z = z_at(picking_px) if picking_visible else float("nan")
    source = "picking_point" if np.isfinite(z) else None
    cloud = backproject_mask(camera, depth, mask) if mask is not None else None
    if depth_rule is not None:
        r = picking_point_3d(picking_px, depth=depth, camera=camera, mask=mask, box=box,
                             top_px=xy[_TOP] if seen[_TOP] else None,
                             length_px=length_px, half_window=half_window, **depth_rule)
        z = r["xyz"][2] if r["xyz"] is not None else float("nan")
        source = r["depth_source"]
        out["depth_reason"] = r["reason"]
        if not picking_visible and source == "picking_point":  # an estimated pixel: its window is the berry's
            source = "estimated"
    if depth_rule is None and not np.isfinite(z) and cloud is not None and len(cloud):
        z, source = float(np.median(cloud[:, 2])), "mask"
    if depth_rule is None and not np.isfinite(z) and seen[_TOP]:
        z = z_at(xy[_TOP])
        source = "top" if np.isfinite(z) else None
    if np.isfinite(z):
        out["picking_xyz"] = xyz(picking_px, z)
        out["depth_source"] = source

    # --- 3-D axis: back-projected top/bottom, else PCA of the berry's point cloud
    axis_xyz = None
    if axis_source == "keypoints":
        zt, zb = z_at(xy[_TOP]), z_at(xy[_BOTTOM])
        if np.isfinite(zt) and np.isfinite(zb):
            tb = backproject_depth(camera, xy[[_TOP, _BOTTOM]], np.array([zt, zb]))
            axis_xyz = axis_from_keypoints(tb[0], tb[1])
    if axis_xyz is None and cloud is not None and len(cloud) >= 3:
        towards = np.r_[axis_px, 0.0] if axis_px is not None else None
        axis_xyz, _ = principal_axis(cloud, towards=towards)
    if axis_xyz is not None and np.all(np.isfinite(axis_xyz)):
        out["axis_xyz"] = axis_xyz.tolist()

    # --- grasp points: their own depth, else the berry's median depth
    z_berry = float(np.median(cloud[:, 2])) if cloud is not None and len(cloud) else float("nan")
    grasp = []
    for i in (_LEFT, _RIGHT):
        zi = z_at(xy[i])
        zi = zi if np.isfinite(zi) else z_berry
        grasp.append(xyz(xy[i], zi) if np.isfinite(zi) else None)
    out["grasp_xyz"] = grasp
    return out
