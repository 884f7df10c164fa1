"""Picking geometry of one detected strawberry (P1): picking point, approach axis, grasp points.

Pure functions on a predicted instance -- its five key-points (order of
:data:`lab.schema.KEYPOINT_NAMES`: picking_point, top, bottom, left_grasp, right_grasp),
optionally its mask -- and an aligned depth map with its camera. Everything 3-D is in the
camera frame (x right, y down, z forward), metres. Back-projection, depth sampling and the
PCA axis are the lab's one implementation each (:func:`lab.camera.backproject_depth`,
:func:`lab.camera.backproject_mask`, :func:`lab.camera.depth_at`, :func:`lab.geometry.principal_axis`).

The picking point lies on the thin peduncle, where depth sensors often return a hole;
its depth then comes from the berry (mask median, else the top key-point). When the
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

from .camera import CameraModel, backproject_depth, backproject_mask, depth_at
from .geometry import principal_axis, unit
from .schema import KEYPOINT_NAMES

__all__ = [
    "axis_from_keypoints",
    "estimate_picking_pixel",
    "picking_geometry",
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


def picking_geometry(
    keypoints: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    depth: np.ndarray | None = None,
    camera: CameraModel | None = None,
    score_thresh: float,
    half_window: int,
    offset_ratio: float,
) -> dict:
    """Picking point, approach axis and grasp points of one instance.

    keypoints : (5, 3) array (x, y, score-or-visibility) in the order of
    ``lab.schema.KEYPOINT_NAMES``; a key-point counts as seen when its third value is
    > ``score_thresh`` (for ground truth use v: 0 unseen, 1 occluded, 2 visible).
    mask : (H, W) bool (optional); depth : (H, W) aligned depth, uint16 mm; camera : its
    :class:`~lab.camera.CameraModel`. Without depth/camera only the 2-D part is filled and the
    3-D fields are None. half_window : depth of a key-point is the median of a
    (2 half_window + 1)^2 window (:func:`lab.camera.depth_at`); offset_ratio : see
    :func:`estimate_picking_pixel`.

    Returns a dict of plain values:
    ``picking_px`` [u, v]; ``picking_visible`` (bool); ``picking_estimated`` (bool: the
    pixel came from top + axis); ``axis_px`` unit top->bottom in the image;
    ``axis_source`` "keypoints" or "pca"; ``picking_xyz`` [x, y, z] m; ``depth_source``
    "picking_point" / "mask" / "top" / None; ``axis_xyz`` unit 3-D; ``grasp_xyz``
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
    elif axis_px is not None and (seen[_TOP] or mask is not None):
        if seen[_TOP]:
            top = xy[_TOP]
        else:  # the mask point furthest against the axis
            pts = _mask_pixels(mask)
            top = pts[np.argmin(pts @ axis_px)]
        picking_px = estimate_picking_pixel(top, axis_px, length_px=length_px, offset_ratio=offset_ratio)
        picking_estimated = True
    else:
        picking_px = xy[_PICK].copy()  # best we have; flagged as not visible
    out = {
        "picking_px": picking_px.tolist(),
        "picking_visible": picking_visible,
        "picking_estimated": picking_estimated,
        "axis_px": None if axis_px is None else axis_px.tolist(),
        "axis_source": axis_source,
        "picking_xyz": None,
        "depth_source": None,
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
    if not np.isfinite(z) and cloud is not None and len(cloud):
        z, source = float(np.median(cloud[:, 2])), "mask"
    if not np.isfinite(z) and seen[_TOP]:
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
