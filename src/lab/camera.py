"""Camera models: pinhole + OpenCV distortion, read from the calibration stage, and the
geometry built on them (pixel -> ray, projection, ray-plane intersection, depth
back-projection, camera <-> robot-base rigid transforms).

Every stage that needs intrinsics reads ``data/calibration/camera.json`` (written by
:mod:`lab.calibration`) or the D435i profile in ``params.yaml``; none keeps its own copy.

Frames and units: 3-D points are metres. The camera frame is OpenCV's (x right, y down,
z forward along the optical axis). A :class:`RigidTransform` ``T_base_cam`` maps camera
coordinates to robot-base coordinates, ``X_base = R @ X_cam + t`` (P2's Eq. 4 with
``X_cam = Z_c K^-1 [u v 1]^T``).
"""

from __future__ import annotations

import os
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from .io import read_json, write_json
from .params import MISSING

__all__ = [
    "PinholeParams",
    "LensParams",
    "PINHOLE_KEYS",
    "DISTORTION_KEYS",
    "CameraModel",
    "load_camera",
    "save_camera",
    "as_camera",
    "RigidTransform",
    "rotation_matrix",
    "pixel_to_ray",
    "project",
    "backproject_depth",
    "backproject_mask",
    "depth_at",
    "depth_window",
    "stereo_depth_sd",
    "ray_plane_intersect",
    "plane_hypothesis",
]

#: a rotation typed by hand (YAML, 4 decimals) is accepted this far from orthonormal and
#: then replaced by the nearest true rotation
_ROTATION_ATOL = 1e-4

#: Termination criteria for :func:`cv2.undistortPoints`: iterate to convergence instead
#: of OpenCV's fixed 5 iterations (which leave a visible error at the image corners).
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)


#: the intrinsics every params camera has, pixels
PINHOLE_KEYS = ("fx", "fy", "cx", "cy", "width", "height")
#: OpenCV's 5-term distortion: all five or none (a distortion-free camera)
DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")


@dataclass
class PinholeParams:
    """The params.yaml schema of a distortion-free camera, pixels: an RGB-D stream whose
    colour is already rectified (``cameras.d435i``) writes no distortion keys at all."""

    fx: float = MISSING
    fy: float = MISSING
    cx: float = MISSING
    cy: float = MISSING
    width: int = MISSING
    height: int = MISSING


@dataclass
class LensParams(PinholeParams):
    """The params.yaml schema of a camera with a real lens: :class:`PinholeParams` plus all
    five OpenCV distortion terms, each required (a misspelt or missing term is an error,
    never a perfect lens)."""

    k1: float = MISSING
    k2: float = MISSING
    p1: float = MISSING
    p2: float = MISSING
    k3: float = MISSING


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics with OpenCV's 5-term distortion.

    K : (3, 3) float, pixels; dist : (5,) k1, k2, p1, p2, k3; image_size : (width, height).
    """

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]

    def __post_init__(self):
        K = np.asarray(self.K, dtype=float)
        dist = np.asarray(self.dist, dtype=float).ravel()
        if K.shape != (3, 3):
            raise ValueError(f"K must be 3x3, got shape {K.shape}")
        if dist.size not in (4, 5, 8, 12, 14):
            raise ValueError(f"dist must have 4, 5, 8, 12 or 14 terms, got {dist.size}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "dist", dist)
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @classmethod
    def from_params(cls, p, *, source: str = "camera") -> "CameraModel":
        """From a :class:`PinholeParams` / :class:`LensParams` or a params mapping with
        fx, fy, cx, cy, width, height and either none of k1 k2 p1 p2 k3 (a distortion-free
        camera) or all five. A missing or unknown key is a ValueError naming it and
        ``source`` (where the mapping came from).

        >>> CameraModel.from_params({"fx": 600, "fy": 600, "cx": 320, "cy": 240, "width": 640, "height": 480}).cx
        320.0
        >>> CameraModel.from_params({"fx": 600, "fy": 600, "cx": 320, "cy": 240, "width": 640, "height": 480,
        ...                          "k_1": 0.05, "k2": 0, "p1": 0, "p2": 0, "k3": 0}, source="demo")
        Traceback (most recent call last):
        ...
        ValueError: demo: unknown key 'k_1' (a camera has fx fy cx cy width height [k1 k2 p1 p2 k3])
        """
        if dataclasses.is_dataclass(p):
            p = dataclasses.asdict(p)
        unknown = [k for k in p if k not in PINHOLE_KEYS + DISTORTION_KEYS]
        if unknown:
            raise ValueError(f"{source}: unknown key {', '.join(repr(k) for k in unknown)} "
                             f"(a camera has fx fy cx cy width height [k1 k2 p1 p2 k3])")
        missing = [k for k in PINHOLE_KEYS if k not in p]
        if missing:
            raise ValueError(f"{source}: missing {', '.join(missing)} (need fx fy cx cy width height)")
        given = [k for k in DISTORTION_KEYS if k in p]
        if given and len(given) < len(DISTORTION_KEYS):
            absent = [k for k in DISTORTION_KEYS if k not in p]
            raise ValueError(f"{source}: missing distortion key {', '.join(repr(k) for k in absent)} "
                             f"(write all of k1 k2 p1 p2 k3, or none for a distortion-free camera)")
        K = np.array([[p["fx"], 0.0, p["cx"]], [0.0, p["fy"], p["cy"]], [0.0, 0.0, 1.0]], dtype=float)
        dist = [float(p[k]) for k in DISTORTION_KEYS] if given else [0.0] * len(DISTORTION_KEYS)
        return cls(K=K, dist=np.array(dist, dtype=float), image_size=(p["width"], p["height"]))

    def crop(self, x0: int, y0: int, width: int, height: int) -> "CameraModel":
        """The camera of the window ``image[y0:y0+height, x0:x0+width]``: principal point shifted.

        >>> CameraModel.from_params({"fx": 600, "fy": 600, "cx": 320, "cy": 240, "width": 640, "height": 480}).crop(20, 40, 100, 80).cx
        300.0
        """
        K = self.K.copy()
        K[0, 2] -= x0
        K[1, 2] -= y0
        return CameraModel(K=K, dist=self.dist, image_size=(width, height))

    @property
    def is_pinhole(self) -> bool:
        """True when every distortion term is zero."""
        return not np.any(self.dist)

    def to_dict(self) -> dict:
        return {
            "image_size": list(self.image_size),
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
        }


def load_camera(path: str | os.PathLike) -> CameraModel:
    """Read a ``camera.json`` written by the calibration stage (or by hand: K, dist, image_size)."""
    path = Path(path)
    d = read_json(path)
    missing = [k for k in ("K", "dist", "image_size") if k not in d]
    if missing:
        raise ValueError(f"{path}: not a camera file, missing {', '.join(missing)}")
    try:
        return CameraModel(K=np.array(d["K"]), dist=np.array(d["dist"]), image_size=tuple(d["image_size"]))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{path}: {exc}") from exc


def save_camera(path: str | os.PathLike, camera: CameraModel, **extra) -> Path:
    """Write ``camera`` (plus ``extra`` fields such as RMS) as JSON, atomically."""
    return write_json(path, {**camera.to_dict(), **extra})


def as_camera(spec, *, source: str = "camera") -> CameraModel:
    """The one reader of intrinsics, whatever form they come in.

    spec : a :class:`CameraModel`; a :class:`PinholeParams`; a path to a ``camera.json``; a mapping with
    ``K``, ``dist``, ``image_size`` (a camera.json's content, e.g. in a ``_truth.json``) or
    with ``fx fy cx cy width height [k1 k2 p1 p2 k3]`` (params.yaml; a missing or unknown
    key is a ValueError naming it and ``source``).

    >>> as_camera({"fx": 612.41, "fy": 610.65, "cx": 314.25, "cy": 237.78, "width": 640, "height": 480}).fy
    610.65
    """
    if isinstance(spec, CameraModel):
        return spec
    if isinstance(spec, (str, os.PathLike)):
        return load_camera(spec)
    if dataclasses.is_dataclass(spec):
        return CameraModel.from_params(spec, source=source)
    if hasattr(spec, "keys"):
        if "K" in spec:
            size = spec.get("image_size") or (spec.get("width"), spec.get("height"))
            if size is None or None in tuple(size):
                raise ValueError("camera: a K matrix needs image_size (or width and height)")
            return CameraModel(K=np.asarray(spec["K"], float), dist=np.asarray(spec["dist"] if spec.get("dist") is not None else np.zeros(5), float),
                               image_size=tuple(size))
        return CameraModel.from_params(spec, source=source)
    raise TypeError(f"camera: cannot read intrinsics from a {type(spec).__name__}")


# --------------------------------------------------------------------------- transforms


def rotation_matrix(axis: str, angle_deg: float) -> np.ndarray:
    """(3, 3) right-handed rotation by ``angle_deg`` degrees about ``axis`` in {"x", "y", "z"}.

    >>> np.round(rotation_matrix("z", 90) @ [1.0, 0.0, 0.0], 12).tolist()
    [0.0, 1.0, 0.0]
    """
    if axis not in ("x", "y", "z"):
        raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
    return Rotation.from_euler(axis, float(angle_deg), degrees=True).as_matrix()


@dataclass(frozen=True)
class RigidTransform:
    """``X_to = R @ X_from + t``. R : (3, 3) rotation; t : (3,) metres.

    Name instances ``T_to_from`` (``T_base_cam`` maps camera points into the robot base).

    >>> T = RigidTransform(rotation_matrix("z", 90), [1.0, 0.0, 0.0])
    >>> np.round(T.inverse().apply(T.apply([0.2, 0.0, 0.0])), 12).tolist()
    [0.2, 0.0, 0.0]
    """

    R: np.ndarray
    t: np.ndarray

    def __post_init__(self):
        R = np.asarray(self.R, dtype=float)
        t = np.asarray(self.t, dtype=float).ravel()
        if R.shape == (3,):  # a rotation vector (axis * angle, radians)
            R = Rotation.from_rotvec(R).as_matrix()
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"R must be 3x3 (or a rotation vector of 3) and t a 3-vector, got {R.shape} and {t.shape}")
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise ValueError("R or t holds NaN or infinite values")
        if not np.allclose(R @ R.T, np.eye(3), rtol=0.0, atol=_ROTATION_ATOL) or np.linalg.det(R) < 0:
            raise ValueError("R is not a rotation matrix (R R^T != I or det(R) < 0)")
        if not np.allclose(R @ R.T, np.eye(3), rtol=0.0, atol=1e-12):
            u, _, vt = np.linalg.svd(R)  # the nearest rotation (orthogonal Procrustes)
            R = u @ vt
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)

    @classmethod
    def identity(cls) -> "RigidTransform":
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_params(cls, p) -> "RigidTransform":
        """From ``{rotation_deg: [rx, ry, rz], translation_mm: [x, y, z]}``.

        The rotation is ``Rz @ Ry @ Rx`` (x first, extrinsic ``xyz`` Euler angles), degrees.
        """
        R = Rotation.from_euler("xyz", p["rotation_deg"], degrees=True).as_matrix()
        return cls(R, np.asarray(p["translation_mm"], dtype=float) / 1000.0)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """points : (..., 3) metres in the source frame -> (..., 3) in the target frame."""
        return np.asarray(points, dtype=float) @ self.R.T + self.t

    def apply_vector(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate directions (no translation): (..., 3) -> (..., 3)."""
        return np.asarray(vectors, dtype=float) @ self.R.T

    def inverse(self) -> "RigidTransform":
        return RigidTransform(self.R.T, -self.R.T @ self.t)

    def __matmul__(self, other: "RigidTransform") -> "RigidTransform":
        """``(A @ B).apply(x) == A.apply(B.apply(x))``."""
        return RigidTransform(self.R @ other.R, self.R @ other.t + self.t)

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous matrix."""
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = self.R, self.t
        return M


# --------------------------------------------------------------------------- geometry


def _as_points2(points) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 1:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must be (N, 2) pixels, got shape {np.shape(points)}")
    return pts


def pixel_to_ray(camera: CameraModel, points) -> np.ndarray:
    """Undistort pixels and return unit viewing rays in the camera frame.

    points : (N, 2) pixels (distorted image) -> (N, 3) unit vectors, z > 0.
    Uses :func:`cv2.undistortPoints` (``P=None``: normalised coordinates) iterated to
    convergence.
    """
    pts = _as_points2(points)
    if len(pts) == 0:
        return np.zeros((0, 3))
    norm = cv2.undistortPoints(
        pts.reshape(-1, 1, 2), camera.K, camera.dist, P=None, criteria=_UNDISTORT_CRITERIA
    ).reshape(-1, 2)
    rays = np.column_stack([norm, np.ones(len(norm))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def project(camera: CameraModel, points_cam) -> np.ndarray:
    """Project camera-frame points (:func:`cv2.projectPoints` with distortion, ``K X / Z`` without).

    points_cam : (N, 3) metres, z > 0 -> (N, 2) pixels.
    """
    pts = np.asarray(points_cam, dtype=float).reshape(-1, 3)
    if len(pts) == 0:
        return np.zeros((0, 2))
    if np.any(pts[:, 2] <= 0):
        raise ValueError("project: every point must lie in front of the camera (z > 0)")
    if camera.is_pinhole:  # K X / Z: exact, and what the Dataset-1 renderer has always used
        uv = (camera.K @ pts.T).T
        return uv[:, :2] / uv[:, 2:3]
    uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera.K, camera.dist)
    return uv.reshape(-1, 2)


def backproject_depth(camera: CameraModel, points, depth) -> np.ndarray:
    """Pixel + depth -> 3-D camera-frame point.

    points : (N, 2) pixels; depth : (N,) metres along the optical axis (the z a depth
    camera reports, not the range) -> (N, 3) metres. ``X = Z * [x', y', 1]`` with
    ``(x', y')`` the undistorted normalised coordinates.
    """
    pts = _as_points2(points)
    z = np.broadcast_to(np.asarray(depth, dtype=float).ravel() if np.ndim(depth) else float(depth), (len(pts),))
    if camera.is_pinhole:
        x = (pts[:, 0] - camera.cx) / camera.fx * z
        y = (pts[:, 1] - camera.cy) / camera.fy * z
        return np.stack([x, y, z.astype(float)], axis=1)
    out = np.full((len(pts), 3), np.nan)
    ok = np.all(np.isfinite(pts), axis=1)
    rays = pixel_to_ray(camera, pts[ok])
    out[ok] = rays / rays[:, 2:3] * z[ok, None]
    return out


def backproject_mask(camera: CameraModel, depth, mask, *, depth_scale: float = 0.001) -> np.ndarray:
    """The point cloud of the masked pixels that hold depth.

    depth : (H, W) array (uint16 mm for the default ``depth_scale``; 0 = hole);
    mask : (H, W) bool -> (N, 3) metres, camera frame, in row-major pixel order.
    """
    depth = np.asarray(depth)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != depth.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} differs from depth shape {depth.shape[:2]}")
    v, u = np.nonzero(mask & (depth > 0))
    z = depth[v, u].astype(np.float64) * depth_scale
    return backproject_depth(camera, np.stack([u, v], axis=1).astype(float), z)


def depth_window(depth, uv, *, half_window: int, depth_range_m=None,
                 depth_scale: float = 0.001) -> tuple[float, int]:
    """``(z, n)`` at pixel ``uv``: the median depth (m) of the valid pixels of the (2w+1)^2
    window and how many there are -- the one depth-window rule (:func:`depth_at`, the
    robot loop's support check).

    depth : (H, W) array (uint16 mm for the default ``depth_scale``; 0 = hole); uv : (u, v)
    pixels. Valid: finite, > 0 and, with ``depth_range_m = (lo, hi)``, inside it. ``(NaN,
    0)`` when no pixel is valid or ``uv`` is not finite / outside the image.

    >>> d = np.zeros((10, 10), np.uint16); d[4:7, 4:7] = 500
    >>> depth_window(d, (5, 5), half_window=2)
    (0.5, 9)
    """
    u, v = float(uv[0]), float(uv[1])
    if not (np.isfinite(u) and np.isfinite(v)):
        return float("nan"), 0
    h, w = depth.shape[:2]
    iu, iv = int(round(u)), int(round(v))
    if not (0 <= iu < w and 0 <= iv < h):
        return float("nan"), 0
    k = max(int(half_window), 0)
    patch = np.asarray(depth[max(iv - k, 0): iv + k + 1, max(iu - k, 0): iu + k + 1], dtype=float) * depth_scale
    ok = np.isfinite(patch) & (patch > 0)
    if depth_range_m is not None:
        lo, hi = depth_range_m
        ok &= (patch >= lo) & (patch <= hi)
    n = int(ok.sum())
    return (float(np.median(patch[ok])) if n else float("nan")), n


def depth_at(depth, uv, *, half_window: int, depth_range_m=None, depth_scale: float = 0.001,
             min_valid: int = 1) -> float:
    """Depth (m) at pixel ``uv``: the median of the valid pixels in a (2w+1)^2 window
    (:func:`depth_window`).

    depth : (H, W) array (uint16 mm for the default ``depth_scale``; 0 = hole); uv : (u, v)
    pixels. Valid: finite, > 0 and, with ``depth_range_m = (lo, hi)``, inside it. NaN when
    fewer than ``min_valid`` (at least 1) pixels are valid or ``uv`` is not finite / outside
    the image.

    >>> d = np.zeros((10, 10), np.uint16); d[4:7, 4:7] = 500
    >>> depth_at(d, (5, 5), half_window=2)
    0.5
    >>> depth_at(d, (5, 5), half_window=2, min_valid=10)
    nan
    """
    z, n = depth_window(depth, uv, half_window=half_window, depth_range_m=depth_range_m, depth_scale=depth_scale)
    return z if n >= max(int(min_valid), 1) else float("nan")


def stereo_depth_sd(z, *, focal_px: float, baseline: float, subpixel: float):
    """RMS depth error of an active stereo camera (D400 series): ``sigma_z = z^2 s / (f B)``.

    z and ``baseline`` in one unit (m or mm); the result is in that unit. ``focal_px`` the
    depth focal length in pixels, ``subpixel`` the disparity RMS in pixels (Intel, "Tuning
    depth cameras for best performance").

    >>> round(float(stereo_depth_sd(500.0, focal_px=612.41, baseline=50.0, subpixel=0.08)), 4)
    0.6532
    """
    z = np.asarray(z, dtype=float)
    return z**2 * subpixel / (focal_px * baseline)


def ray_plane_intersect(origins, directions, plane_point, plane_normal) -> np.ndarray:
    """Intersect rays ``o + s d`` (s >= 0) with the plane through ``plane_point``.

    origins : (N, 3) or (3,); directions : (N, 3); plane_point, plane_normal : (3,).
    Returns (N, 3); rows are NaN where the ray is parallel to the plane or the plane lies
    behind the origin.
    """
    d = np.atleast_2d(np.asarray(directions, dtype=float))
    o = np.broadcast_to(np.asarray(origins, dtype=float), d.shape)
    n = np.asarray(plane_normal, dtype=float)
    n = n / np.linalg.norm(n)
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((np.asarray(plane_point, dtype=float) - o) @ n) / denom
    bad = (np.abs(denom) < 1e-12) | ~(s >= 0)
    s = np.where(bad, 0.0, s)
    out = o + s[:, None] * d
    out[bad] = np.nan
    return out


def plane_hypothesis(camera: CameraModel, points, T_base_cam: RigidTransform, plane_point, plane_normal) -> np.ndarray:
    """P2's vertical-plane hypothesis (its Eq. 4): the 3-D point where each pixel's ray
    meets a known plane, in the robot-base frame.

    points : (N, 2) pixels; plane_point, plane_normal : (3,) base frame, metres ->
    (N, 3) base-frame metres (NaN where the ray misses the plane).
    """
    rays = T_base_cam.apply_vector(pixel_to_ray(camera, points))
    return ray_plane_intersect(T_base_cam.t, rays, plane_point, plane_normal)
