"""What a camera and the lab's detector give: depth-refined masks, a trusted axis, an occlusion
cue from the depth, and the inputs each weight method reads.

"Camera-only" means the detector's outputs (mask, key-points and their scores) + the depth map
+ the intrinsics, nothing else. :func:`detector_berry` is the one function of the end-to-end
path that turns one predicted instance into a feature row, and its arguments are exactly that:
no annotation, visibility flag or generator truth can reach it (a test runs it on a sample
whose truth fields raise on access).

- :func:`refine_mask_depth` -- Mask R-CNN's 28 x 28 mask, pasted into the box, is coarse; the
  berry is a compact depth blob inside it: keep the pixels near the mask (grown by
  ``grow_px``) whose depth lies in the berry's robust depth range (median of the mask's core
  - ``front`` / + ``back`` apparent radii, +- ``noise_mm``), the component that holds the core,
  plus the depth holes (``0``) of the coarse mask within ``hole_px`` of it (the rim of a berry
  is where a depth camera loses the surface) and the holes it encloses. Nearer pixels (a leaf
  or a berry in front) and farther ones (background bleed) leave the mask.
- :func:`border_occlusion` -- the share of the mask's border pixels with a surface more than
  ``step_mm`` nearer just outside: something in front hides part of the berry.
- :func:`keypoint_axis` -- the predicted top / bottom key-points when they agree with the
  mask (inside it, along its principal axis, spanning most of it), else None (the solid's axis
  is then the mask's principal axis).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from ..camera import CameraModel
from ..geometry import principal_axis
from ..schema import KEYPOINT_NAMES
from .revolution import fast_median, mask_box

__all__ = ["CAMERA_ONLY_INPUTS", "ANNOTATED_INPUTS", "method_inputs", "refine_mask_depth", "border_occlusion",
           "keypoint_axis", "detector_berry"]

#: what a camera + the lab's detector give (the end-to-end path reads nothing else)
CAMERA_ONLY_INPUTS = ("detector_mask", "detector_keypoints", "depth", "intrinsics")
#: the stage's ablation table: annotated masks and key-points (hidden ones are exact
#: projections of the true 3-D points), visibility flags from the renderer's z-buffer
ANNOTATED_INPUTS = ("annotated_mask", "annotated_keypoints", "annotated_hidden_keypoints", "truth_visibility", "depth",
                    "intrinsics")
#: the methods that read no key-point (the mask's own axis) or neither mask geometry nor depth
_NO_KEYPOINTS = ("revolution_nokp", "rf_p1", "svr_p1", "rf_p1_pca", "svr_p1_pca", "rf_p1_pca_dist",
                 "rf_p1_pca_volume", "rf_p1_pca_dist_volume", "pointnet")
_TOP, _BOTTOM = KEYPOINT_NAMES.index("top"), KEYPOINT_NAMES.index("bottom")


def method_inputs(method: str, *, source: str) -> list[str]:
    """What a weight method reads, from ``source`` ``"detector"`` (end to end) or ``"annotated"``
    (the ablation table). The oracle reads the generator's true volume and density.

    >>> method_inputs("revolution_rf", source="detector")
    ['detector_mask', 'detector_keypoints', 'depth', 'intrinsics']
    >>> method_inputs("rf_p1", source="annotated")
    ['annotated_mask', 'depth', 'intrinsics']
    >>> method_inputs("cnn", source="detector")
    ['detector_mask', 'rgb', 'depth', 'intrinsics']
    """
    if source not in ("detector", "annotated"):
        raise ValueError(f"source must be 'detector' or 'annotated', got {source!r}")
    if method == "oracle":
        return ["truth_volume", "truth_density"]
    base = list(CAMERA_ONLY_INPUTS if source == "detector" else ANNOTATED_INPUTS)
    if method in _NO_KEYPOINTS or method == "cnn":
        base = [b for b in base if "keypoints" not in b and b != "truth_visibility"]
    if method == "cnn":
        base.insert(1, "rgb")
    return base


def refine_mask_depth(depth_mm: np.ndarray, mask: np.ndarray, *, focal_px: float, grow_px: int, front: float,
                      back: float, noise_mm: float, hole_px: int, core_px: int = 2) -> np.ndarray:
    """(H, W) bool: the coarse ``mask`` cut and grown to the berry's depth blob (module doc).

    depth_mm : (H, W) uint16, mm (0 = hole); focal_px : the camera's focal length (the apparent
    radius in mm: sqrt(area / pi) x median depth / focal); front / back : the depth range
    around the core's median in apparent radii (a berry's visible surface spans about one
    radius of depth); the mask is returned unchanged when its core has fewer than 10 depths.

    >>> d = np.full((40, 40), 900, np.uint16); d[10:30, 10:30] = 400   # a square "berry" on a far background
    >>> coarse = np.zeros((40, 40), bool); coarse[8:28, 12:32] = True  # shifted by 2 px: bleeds onto the background
    >>> r = refine_mask_depth(d, coarse, focal_px=600.0, grow_px=3, front=0.7, back=1.0, noise_mm=4.0, hole_px=1)
    >>> bool(r[11:29, 11:29].all()), int(r.sum()), int((r & (d == 900)).sum())   # the square but its 4 corners
    (True, 396, 0)
    """
    from scipy import ndimage as ndi

    m = np.asarray(mask, bool)
    x0, y0, bw, bh = mask_box(m)
    if bw == 0:
        return m.copy()
    g = int(grow_px) + int(hole_px) + 2
    ya, yb, xa, xb = max(y0 - g, 0), min(y0 + bh + g, m.shape[0]), max(x0 - g, 0), min(x0 + bw + g, m.shape[1])
    sub, d = m[ya:yb, xa:xb], np.asarray(depth_mm[ya:yb, xa:xb], float)
    core = ndi.binary_erosion(sub, iterations=int(core_px)) if core_px else sub
    if core.sum() < 10:
        core = sub
    z = d[core & (d > 0)]
    if len(z) < 10:
        return m.copy()
    out, _, _ = _depth_blob(d, sub, core, fast_median(z), focal_px, grow_px, front, back, noise_mm, hole_px)
    if out is None:
        return m.copy()
    full = np.zeros(m.shape, bool)
    full[ya:yb, xa:xb] = out
    return full


def _depth_blob(d, sub, core, med, focal_px, grow_px, front, back, noise_mm, hole_px):
    """The component of the in-range pixels near ``sub`` that holds most of ``core`` -> (mask or
    None, the range's far end mm, the apparent radius mm)."""
    from scipy import ndimage as ndi

    r_mm = np.sqrt(sub.sum() / np.pi) * med / float(focal_px)
    lo, hi = med - front * r_mm - noise_mm, med + back * r_mm + noise_mm
    band = ndi.binary_dilation(sub, iterations=int(grow_px)) if grow_px else sub
    ok = band & (d >= lo) & (d <= hi)
    ok = ndi.binary_opening(ok, iterations=1)
    lab, n = ndi.label(ok)
    if n == 0:
        return None, hi, r_mm
    cnt = np.bincount(lab[core], minlength=n + 1)
    cnt[0] = 0
    if cnt.max() == 0:
        return None, hi, r_mm
    out = lab == cnt.argmax()
    holes = d == 0
    if hole_px:
        out |= ndi.binary_dilation(out, iterations=int(hole_px)) & holes & sub
    out |= ndi.binary_fill_holes(out) & holes
    return out, hi, r_mm


def border_occlusion(depth_mm: np.ndarray, mask: np.ndarray, *, step_mm: float, ring_px: int = 2) -> float:
    """Share of the mask's border pixels with a surface more than ``step_mm`` nearer than the
    berry's edge within ``ring_px`` outside it (a depth discontinuity towards the camera: a
    leaf or a berry in front); 0.0 for an empty mask or no valid depth on the border.

    >>> d = np.full((30, 30), 500, np.uint16); m = np.zeros((30, 30), bool); m[10:20, 10:20] = True
    >>> border_occlusion(d, m, step_mm=10.0)
    0.0
    >>> d[10:20, 20:24] = 300                       # a nearer surface along the right side
    >>> round(border_occlusion(d, m, step_mm=10.0), 2)
    0.33
    """
    import cv2

    m = np.asarray(mask, bool)
    x0, y0, bw, bh = mask_box(m)
    if bw == 0:
        return 0.0
    g = int(ring_px) + 1
    ya, yb, xa, xb = max(y0 - g, 0), min(y0 + bh + g, m.shape[0]), max(x0 - g, 0), min(x0 + bw + g, m.shape[1])
    sub = np.ascontiguousarray(m[ya:yb, xa:xb], dtype=np.uint8)
    d = np.asarray(depth_mm[ya:yb, xa:xb], np.float32)
    k3 = np.ones((3, 3), np.uint8)
    edge = sub.astype(bool) & ~cv2.erode(sub, k3, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    edge &= d > 0
    if not edge.any():
        return 0.0
    outside = (cv2.dilate(sub, k3, iterations=int(ring_px)).astype(bool) & ~sub.astype(bool)) & (d > 0)
    # the nearest surface outside the mask within ring_px of each border pixel
    big = np.float32(1e9)
    near = cv2.erode(np.where(outside, d, big), np.ones((2 * ring_px + 1, 2 * ring_px + 1), np.uint8))
    occ = edge & (near < d - float(step_mm))
    return float(occ.sum() / edge.sum())


def keypoint_axis(keypoints: Optional[np.ndarray], mask: np.ndarray, *, max_angle_deg: float,
                  min_span: float, max_out_px: float) -> Optional[np.ndarray]:
    """The (5, 3) key-points when their top -> bottom axis agrees with the mask, else None; the
    top / bottom are moved along their axis to the mask's extent (the direction is the
    key-points', the length the mask's).

    Agrees: both key-points within ``max_out_px`` of the mask, the axis within ``max_angle_deg``
    of the mask's principal axis (pixels) or the mask nearly round (principal sd ratio < 1.15,
    where any axis will do), and the key-points spanning at least ``min_span`` of the mask's
    extent along the axis.

    >>> m = np.zeros((60, 60), bool); m[10:50, 22:38] = True
    >>> kp = np.zeros((5, 3)); kp[_TOP] = [30, 11, 2]; kp[_BOTTOM] = [30, 48, 2]
    >>> keypoint_axis(kp, m, max_angle_deg=25, min_span=0.6, max_out_px=4)[[_TOP, _BOTTOM], :2].tolist()
    [[30.0, 10.0], [30.0, 49.0]]
    >>> kp[_BOTTOM] = [55, 20, 2]                      # off the mask, across it
    >>> keypoint_axis(kp, m, max_angle_deg=25, min_span=0.6, max_out_px=4) is None
    True
    """
    if keypoints is None:
        return None
    from scipy import ndimage as ndi

    kp = np.asarray(keypoints, float).reshape(-1, 3)
    t, b = kp[_TOP, :2], kp[_BOTTOM, :2]
    m = np.asarray(mask, bool)
    v, u = np.nonzero(m)
    if len(u) < 10:
        return None
    H, W = m.shape
    x0, y0, bw, bh = mask_box(m)
    pad = int(np.ceil(max_out_px)) + 1
    ya, xa = max(y0 - pad, 0), max(x0 - pad, 0)
    sub = m[ya : min(y0 + bh + pad, H), xa : min(x0 + bw + pad, W)]
    dist = ndi.distance_transform_edt(~sub)
    for p in (t, b):
        i, j = int(round(p[1])) - ya, int(round(p[0])) - xa
        if not (0 <= i < dist.shape[0] and 0 <= j < dist.shape[1]) or dist[i, j] > max_out_px:
            return None
    ax = b - t
    n = float(np.linalg.norm(ax))
    if n < 2.0:
        return None
    ax = ax / n
    pts = np.column_stack([u, v]).astype(float)
    d, sd = principal_axis(pts)
    c = pts - pts.mean(axis=0)
    _, s, _ = np.linalg.svd(c[:: max(len(c) // 2000, 1)], full_matrices=False)
    round_mask = s[0] < 1.15 * s[1]
    if not round_mask and np.degrees(np.arccos(min(abs(float(ax @ d)), 1.0))) > max_angle_deg:
        return None
    proj = (pts - t) @ ax
    lo, hi = float(proj.min()), float(proj.max())
    if n < min_span * (hi - lo):
        return None
    # the direction from the key-points, the extent from the mask and the key-points: a
    # key-point short of the berry's end would cut the solid, one past the visible mask (an
    # end hidden by a leaf, where max_out_px allows it) extends it
    lo, hi = min(lo, 0.0), max(hi, n)
    out = kp.copy()
    out[_TOP, :2], out[_BOTTOM, :2] = t + lo * ax, t + hi * ax
    return out


def detector_berry(depth_mm: np.ndarray, camera: CameraModel, instance_mask: np.ndarray,
                   instance_keypoints: Optional[np.ndarray], cfg, rng: np.random.Generator):
    """One predicted berry -> (features dict, cloud (M, 3) m, mask used (H, W) bool): camera-only.

    depth_mm : (H, W) uint16, mm; camera : intrinsics; instance_mask : the detector's (H, W)
    bool mask; instance_keypoints : its (5, 3) key-points (x, y, score) or None; cfg : the
    :class:`~.config.WeightConfig` (``end_to_end`` refinement and axis settings, ``features``,
    ``revolution``). The key-points' third column is a detector score, not a visibility flag:
    ``kp_hidden`` is 1 when the key-point axis is not trusted (the mask's axis is used). Where
    the occlusion cue (:func:`border_occlusion` >= ``occluded_border_min``) says something in
    front hides part of the berry, a key-point may lie up to ``kp_occluded_out_px`` outside the
    visible mask (the detector places hidden key-points where the end would be), and the solid
    runs to it (hidden slices bridged by :mod:`.revolution`'s concave envelope).
    Raises :class:`~.features.SkipBerry` as :func:`~.features.berry_core`.
    """
    from .features import berry_core

    e = cfg.end_to_end
    mask = np.asarray(instance_mask, bool)
    if e.refine:
        mask = refine_mask_depth(depth_mm, mask, focal_px=0.5 * (camera.fx + camera.fy), grow_px=e.grow_px,
                                 front=e.depth_front, back=e.depth_back, noise_mm=e.noise_mm, hole_px=e.hole_px)
    occluded = border_occlusion(depth_mm, mask, step_mm=cfg.features.occlusion_step_mm) >= e.occluded_border_min
    kp = keypoint_axis(instance_keypoints, mask, max_angle_deg=e.kp_max_angle_deg, min_span=e.kp_min_span,
                       max_out_px=e.kp_occluded_out_px if occluded else e.kp_max_out_px) if e.keypoints else None
    rev = dataclasses.replace(cfg.revolution, axis_refit=e.axis_refit)
    feats, pts, _, _ = berry_core(depth_mm, mask, camera, cfg.features, rng, rev=rev,
                                  keypoints=None if kp is None else _as_visible(kp))
    feats["kp_hidden"] = float(kp is None)
    return feats, pts, mask


def _as_visible(kp: np.ndarray) -> np.ndarray:
    """Key-points with the score column replaced by 2 (visible): a score is no visibility flag."""
    k = np.asarray(kp, float).reshape(-1, 3).copy()
    k[:, 2] = 2.0
    return k
