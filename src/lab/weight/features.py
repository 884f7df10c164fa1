"""One berry's point cloud and P1's features: cloud cleaning, closed shell, hull, PCA.

Per berry (P1, Tafuro et al. ICRA 2022, Sect. IV-C and Fig. 2): the instance mask cuts the
raw depth (holes dropped) and :func:`lab.camera.backproject_mask` lifts the pixels into a
camera-frame cloud (metres); a robust depth gate and Open3D's statistical outlier removal
clean it; the visible shell is mirrored about the rim plane and the convex hull of shell +
mirror is the closed body (its volume: ``hull_volume_cm3``); :func:`lab.geometry.principal_axis`
of the hull vertices is P1's primary principal component.

Feature groups (columns in :data:`FEATURE_GROUPS`): ``bbox`` (box area, px^2), ``mask``
(mask area px, mask area / box area), ``hist`` (P1's 12-bin histogram of the berry's gated
depths, all of its valid pixels, over a fixed metric range ``hist_range``: it carries distance
and size; ``"berry"``, its own min..max, carries neither), ``pca`` (unit direction, sign towards
+y, and its standard deviation, mm); added here and ablated: ``dist`` (median depth, m),
``volume`` (mirrored-hull volume, cm^3; with ``rim: axis`` the mirror plane is the depth of
the solid of revolution's axis, :mod:`.revolution`, not a quantile of silhouette depths) and
``revolution`` (the solid of revolution's volume, cm^3, and its camera-side occlusion cues:
the mask's share of the solid's silhouette and the flags of :mod:`.revolution`).
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np

from ..camera import CameraModel, backproject_mask
from ..geometry import principal_axis
from ..schema import KEYPOINT_NAMES
from .config import FeaturesConfig, RevolutionConfig
from .revolution import fast_median, mask_box, revolution_volume

__all__ = [
    "N_BINS",
    "FEATURE_GROUPS",
    "FEATURE_SETS",
    "SkipBerry",
    "feature_columns",
    "clean_cloud",
    "closed_shell",
    "convex_hull",
    "hull_volume",
    "berry_features",
    "berry_geometry",
    "cnn_input",
    "berry_core",
    "berry_revolution",
]

#: P1's depth histogram: 12 bins (Sect. IV-C)
N_BINS = 12
FEATURE_GROUPS: dict[str, list[str]] = {
    "bbox": ["bbox_area_px"],
    "mask": ["mask_area_px", "mask_fill"],
    "hist": [f"hist_{i:02d}" for i in range(N_BINS)],
    "pca": ["pc1_x", "pc1_y", "pc1_z", "pc1_sd_mm"],
    "dist": ["distance_m"],
    "volume": ["hull_volume_cm3"],
    "revolution": ["revolution_volume_cm3", "revolution_fill", "frame_cut", "kp_hidden", "asymmetric", "occluded_border"],
}

#: named feature sets: P1's vector with/without the PCA feature, and the additions
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "p1_pca": ("bbox", "mask", "hist", "pca"),
    "p1": ("bbox", "mask", "hist"),
    "p1_pca_dist": ("bbox", "mask", "hist", "pca", "dist"),
    "p1_pca_volume": ("bbox", "mask", "hist", "pca", "volume"),
    "p1_pca_dist_volume": ("bbox", "mask", "hist", "pca", "dist", "volume"),
    "p1_pca_revolution": ("bbox", "mask", "hist", "pca", "dist", "revolution"),
    "revolution_cues": ("bbox", "mask", "dist", "revolution"),
}

#: the mirror image keeps only points this far (m) in front of the rim plane
_MIRROR_EPS_M = 5e-4
#: the depth histogram's values are rounded to this many decimals of a mm
_HIST_DECIMALS_MM = 6
#: the silhouette gives the rim plane only with at least this many points
_MIN_EDGE_POINTS = 8
#: the top (calyx) and bottom (tip) key-points' rows
_TOP, _BOTTOM = KEYPOINT_NAMES.index("top"), KEYPOINT_NAMES.index("bottom")


class SkipBerry(Exception):
    """A berry that yields no usable point cloud; ``reason`` is counted, never fatal."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def feature_columns(feature_set) -> list[str]:
    """Column names of a named feature set (or a sequence of group names).

    >>> feature_columns("p1_pca")[-4:]
    ['pc1_x', 'pc1_y', 'pc1_z', 'pc1_sd_mm']
    """
    groups = FEATURE_SETS[feature_set] if isinstance(feature_set, str) else feature_set
    return [c for g in groups for c in FEATURE_GROUPS[g]]


def _depth_gate(z: np.ndarray, cfg: FeaturesConfig) -> np.ndarray:
    """(N,) bool: |z - median| <= max(gate_k * 1.4826 MAD, gate_min_m)."""
    med = fast_median(z)
    mad = 1.4826 * fast_median(np.abs(z - med))
    return np.abs(z - med) <= max(cfg.gate_k * mad, cfg.gate_min_m)


def clean_cloud(points: np.ndarray, *, cfg: FeaturesConfig, edge: Optional[np.ndarray] = None,
                rng: np.random.Generator, gate: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """Remove outliers from a segmented berry cloud.

    points : (N, 3) m -> ((M, 3) m, (M,) bool silhouette flags), M <= ``cfg.max_points``.

    A depth gate (|z - median| <= max(gate_k * 1.4826 MAD, gate_min_m)) drops mask bleed onto
    leaves/background; a subsample to ``max_points`` bounds the cost: up to half of it evenly
    spaced silhouette points (``edge``, (N,) bool; they bound the hull), the rest drawn at
    random from the interior; Open3D's statistical outlier removal (``sor_neighbors`` = 0
    disables it) drops flying pixels. Raises :class:`SkipBerry` when fewer than
    ``min_points`` remain. ``gate``: the depth gate of ``points`` when the caller has it.
    """
    import open3d as o3d

    if len(points) < cfg.min_points:
        raise SkipBerry("no_depth" if len(points) == 0 else "too_few_points")
    keep = _depth_gate(points[:, 2], cfg) if gate is None else gate
    points = points[keep]
    e = np.zeros(len(points), bool) if edge is None else np.asarray(edge, bool)[keep]
    n_max = cfg.max_points
    if n_max and len(points) > n_max:
        ei, ii = np.flatnonzero(e), np.flatnonzero(~e)
        n_e = min(len(ei), n_max // 2)
        ei = ei[np.linspace(0, len(ei) - 1, n_e).astype(int)] if n_e else ei[:0]
        ii = rng.choice(ii, min(len(ii), n_max - n_e), replace=False)
        sel = np.concatenate([ei, ii])
        points, e = points[sel], e[sel]
    k = cfg.sor_neighbors
    if k and len(points) > k + 1:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        _, kept = pc.remove_statistical_outlier(nb_neighbors=int(k), std_ratio=float(cfg.sor_std))
        kept = np.asarray(kept, dtype=np.int64)
        points, e = points[kept], e[kept]
    if len(points) < cfg.min_points:
        raise SkipBerry("too_few_points")
    return points, e


def closed_shell(points: np.ndarray, *, rim_z: Optional[float], rim_quantile: float) -> np.ndarray:
    """Close a single-view shell by mirroring it about the rim plane.

    points : (N, 3) m, the visible (front) surface. The rim plane is ``z = rim_z`` (in the
    pipeline: the ``rim_quantile`` of the silhouette points' depths) or, with ``rim_z=None``,
    the ``rim_quantile`` of all depths. Returns (N + M, 3) m: the shell and the mirror image
    ``z' = 2 z_rim - z`` of its M points more than 0.5 mm in front of the rim plane.

    >>> closed_shell(np.array([[0, 0, 0.40], [0, 0, 0.41]]), rim_z=0.41, rim_quantile=1.0)[:, 2].round(3).tolist()
    [0.4, 0.41, 0.42]
    """
    zr = float(rim_z) if rim_z is not None else float(np.quantile(points[:, 2], rim_quantile))
    # points on (or behind) the rim plane would mirror onto themselves: near-duplicates
    # that make Qhull slow; mirror only those in front of it
    mirror = points[points[:, 2] < zr - _MIRROR_EPS_M].copy()
    mirror[:, 2] = 2.0 * zr - mirror[:, 2]
    return np.concatenate([points, mirror], axis=0)


def convex_hull(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open3D convex hull of (N, 3) points -> (vertices (V, 3), triangles (T, 3) int)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    try:
        mesh, _ = pc.compute_convex_hull(joggle_inputs=True)  # QJ: depth is mm-quantised, near-coplanar input is slow
    except RuntimeError as exc:  # degenerate (flat / collinear) input
        raise SkipBerry("degenerate_hull") from exc
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def hull_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Volume of a closed triangle mesh (divergence theorem), in the unit^3 of vertices.

    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    >>> round(hull_volume(v, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])), 6)
    0.166667
    """
    if len(triangles) == 0:
        return 0.0
    a, b, c = vertices[triangles[:, 0]], vertices[triangles[:, 1]], vertices[triangles[:, 2]]
    centre = vertices.mean(axis=0)
    a, b, c = a - centre, b - centre, c - centre
    return float(abs(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)


def berry_revolution(depth_mm, mask, camera, rev: RevolutionConfig, keypoints, **over) -> dict:
    """:func:`~.revolution.revolution_volume` with the top / bottom of ``keypoints`` ((5, 3),
    :data:`lab.schema.KEYPOINT_NAMES` order; None: the mask's axis); ``over`` replaces keys."""
    kw = {"slice_px": rev.slice_px, "axis_refit": rev.axis_refit, "end_margin_px": rev.end_margin_px,
          "radius": rev.radius, "tilt": rev.tilt, **over}
    if keypoints is None:
        return revolution_volume(depth_mm, mask, camera, top_uv=None, bottom_uv=None, **kw)
    kp = np.asarray(keypoints, float).reshape(-1, 3)
    hidden = bool(kp[_TOP, 2] == 1 or kp[_BOTTOM, 2] == 1)
    return revolution_volume(depth_mm, mask, camera, top_uv=kp[_TOP, :2], bottom_uv=kp[_BOTTOM, :2],
                             kp_hidden=hidden, **kw)


def berry_core(depth_mm, mask, camera: CameraModel, cfg: FeaturesConfig, rng, *, rev: RevolutionConfig,
                keypoints=None):
    """Shared per-berry work: solid of revolution, cloud, hull, PCA, features (dict) and timings (dict, s)."""
    import cv2

    t0 = time.perf_counter()
    mask = np.asarray(mask, bool)
    box = mask_box(mask)  # once: the full-image mask is touched only here
    sor = berry_revolution(depth_mm, mask, camera, rev, keypoints, box=box)
    tr = time.perf_counter()
    x0, y0, bw, bh = box
    if bw == 0 or bh == 0:
        raise SkipBerry("empty_mask")
    sub = np.ascontiguousarray(mask[y0 : y0 + bh, x0 : x0 + bw])
    dsub = depth_mm[y0 : y0 + bh, x0 : x0 + bw]
    # silhouette pixels (mask minus its erosion): they bound the hull, so a subsample keeps them
    eroded = cv2.erode(sub.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    edge = sub & ~eroded.astype(bool)
    valid = sub & (dsub > 0)
    raw = backproject_mask(camera.crop(x0, y0, bw, bh), dsub, sub)
    if len(raw) == 0:
        raise SkipBerry("no_depth")
    gate = _depth_gate(raw[:, 2], cfg) if len(raw) >= cfg.min_points else None  # the cloud's and the histogram's
    pts, is_edge = clean_cloud(raw, cfg=cfg, edge=edge[valid], rng=rng, gate=gate)
    t1 = time.perf_counter()
    use_edge = cfg.rim == "edge" and is_edge.sum() >= _MIN_EDGE_POINTS
    rim_z = float(np.quantile(pts[is_edge, 2], cfg.rim_quantile)) if use_edge else None
    if cfg.rim == "axis" and np.isfinite(sor["axis_depth_m"]):
        rim_z = sor["axis_depth_m"]
    closed = closed_shell(pts, rim_z=rim_z, rim_quantile=cfg.rim_quantile)
    verts, tris = convex_hull(closed)
    vol = hull_volume(verts, tris)
    t2 = time.perf_counter()
    d, sd = principal_axis(verts)
    t3 = time.perf_counter()
    bbox_area = float(bw * bh)
    mask_area = float(sub.sum())
    # depth is quantised (mm): round off the back-projection's float noise so that values on a
    # bin edge fall in the same bin whatever the arithmetic
    if cfg.hist_points == "cloud":
        zmm = np.round(pts[:, 2] * 1000.0, _HIST_DECIMALS_MM)
    else:
        zraw = raw[:, 2]
        zmm = np.round(zraw[gate] * 1000.0, _HIST_DECIMALS_MM)
    hr = cfg.hist_range
    lo, hi = (zmm.min(), zmm.max()) if hr in (None, "berry") else (float(hr[0]), float(hr[1]))
    if hi <= lo:
        hi = lo + 1.0
    hist, _ = np.histogram(zmm, bins=N_BINS, range=(lo, hi))
    from .camera_only import border_occlusion

    t4 = time.perf_counter()
    feats = {
        "bbox_area_px": bbox_area,
        "mask_area_px": mask_area,
        "mask_fill": mask_area / bbox_area,
        **{f"hist_{i:02d}": float(h) for i, h in enumerate(hist)},
        "pc1_x": float(d[0]),
        "pc1_y": float(d[1]),
        "pc1_z": float(d[2]),
        "pc1_sd_mm": sd * 1000.0,
        "distance_m": fast_median(pts[:, 2]),
        "hull_volume_cm3": vol * 1e6,
        "n_points": float(len(pts)),
        **sor,
        "occluded_border": border_occlusion(depth_mm, mask, step_mm=cfg.occlusion_step_mm),
    }
    timing = {"revolution": tr - t0, "cloud": t1 - tr, "hull": t2 - t1, "pca": t3 - t2, "other": t4 - t3}
    return feats, pts, (verts, tris), timing


def berry_features(depth_mm: np.ndarray, mask: np.ndarray, camera: CameraModel, *, cfg: FeaturesConfig,
                   rev: RevolutionConfig, seed: int, keypoints=None) -> dict[str, float]:
    """Feature dict of one berry (columns of :data:`FEATURE_GROUPS`, ``n_points`` and
    :data:`~.revolution.REVOLUTION_COLUMNS`).

    depth_mm : (H, W) uint16, mm; mask : (H, W) bool; keypoints : (5, 3) x, y, v in
    :data:`lab.schema.KEYPOINT_NAMES` order (None: the solid of revolution about the mask's
    principal axis). Raises :class:`SkipBerry` (reason ``empty_mask``, ``no_depth``,
    ``too_few_points``, ``degenerate_hull``).
    """
    feats, _, _, _ = berry_core(depth_mm, np.asarray(mask, bool), camera, cfg, np.random.default_rng(seed),
                                 rev=rev, keypoints=keypoints)
    return feats


def berry_geometry(depth_mm: np.ndarray, mask: np.ndarray, camera: CameraModel, *, cfg: FeaturesConfig,
                   rev: RevolutionConfig, seed: int, keypoints=None) -> dict:
    """Everything of one berry for a P1 Fig. 2-like figure.

    Returns dict: points (M, 3) m (cleaned visible cloud), hull_vertices (V, 3) m,
    hull_triangles (T, 3) int, axis (3,) unit, centre (3,) m, sd_m, features.
    """
    feats, pts, (v, t), _ = berry_core(depth_mm, np.asarray(mask, bool), camera, cfg, np.random.default_rng(seed),
                                        rev=rev, keypoints=keypoints)
    axis, sd = principal_axis(v)
    return {"points": pts, "hull_vertices": v, "hull_triangles": t, "axis": axis, "centre": v.mean(axis=0),
            "sd_m": sd, "features": feats}


def _crop(img: np.ndarray, cy: int, cx: int, size: int) -> np.ndarray:
    """Fixed-size window centred at (cy, cx), zero-padded; keeps the apparent size."""
    h, w = img.shape[:2]
    half = size // 2
    out = np.zeros((size, size) + img.shape[2:], img.dtype)
    y0, x0 = cy - half, cx - half
    ys, xs = max(y0, 0), max(x0, 0)
    ye, xe = min(y0 + size, h), min(x0 + size, w)
    if ye > ys and xe > xs:
        out[ys - y0 : ye - y0, xs - x0 : xe - x0] = img[ys:ye, xs:xe]
    return out


def cnn_input(rgb: Optional[np.ndarray], depth_mm: np.ndarray, mask: np.ndarray, *, crop_px: int,
              out_px: int) -> np.ndarray:
    """(4, s, s) float32 input of the two-stream CNN: masked RGB in [0, 1] and masked depth
    in m, in a fixed ``crop_px`` window centred on the mask's box, resized to ``out_px``.

    >>> m = np.zeros((20, 20), bool); m[5:10, 5:10] = True
    >>> cnn_input(None, np.full((20, 20), 500, np.uint16), m, crop_px=8, out_px=4).shape
    (4, 4, 4)
    """
    import cv2

    rows, cols = np.nonzero(mask)
    cy, cx = int((rows.min() + rows.max()) // 2), int((cols.min() + cols.max()) // 2)
    m = mask.astype(np.float32)
    rgbm = (rgb.astype(np.float32) / 255.0) * m[..., None] if rgb is not None else np.zeros(mask.shape + (3,), np.float32)
    dm = depth_mm.astype(np.float32) / 1000.0 * m
    stack = np.concatenate([rgbm, dm[..., None]], axis=2)
    crop = _crop(stack, cy, cx, int(crop_px))
    crop = cv2.resize(crop, (int(out_px), int(out_px)), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(crop.transpose(2, 0, 1), dtype=np.float32)
