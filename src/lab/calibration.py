"""Chessboard camera calibration (seed paper P2, its Table 1), with OpenCV.

Two sources of photos, one code path:

- :func:`render_views` renders synthetic chessboard photos from ground-truth
  intrinsics (P2's camera by default, ``params.yaml: calibration.truth``): a planar
  board at a random pose, projected through the *distorted* camera, with optical blur,
  sensor noise, exposure and vignetting;
- :func:`read_images` reads real photos from a folder.

:func:`calibrate` detects the inner corners (``cv2.findChessboardCorners`` +
``cv2.cornerSubPix``), runs ``cv2.calibrateCamera`` and returns a
:class:`CalibrationResult`, which writes ``camera.json`` (read by every later stage
through :func:`lab.camera.load_camera`).

Command line for real photos::

    python -m lab calibrate --images DIR --pattern 9x6 --square-mm 25 --out camera.json
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np
from tqdm.auto import tqdm

from .camera import CameraModel, LensParams, save_camera
from .papers import CAMERAS, camera_params
from .params import MISSING, load_config

__all__ = [
    "CalibrationConfig",
    "RenderConfig",
    "truth_camera",
    "CalibrationError",
    "CalibrationResult",
    "RenderedView",
    "board_points",
    "render_views",
    "render_view",
    "detect_corners",
    "read_images",
    "calibrate",
    "calibrate_folder",
    "relative_errors",
    "match_corner_order",
    "corner_detection_errors",
]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class CalibrationError(ValueError):
    """The photos cannot give a calibration (too few boards, mixed sizes...)."""


@dataclass
class RenderConfig:
    """params.yaml ``calibration.render``: how the synthetic photos are taken."""

    distance_m: list[float] = MISSING      # board centre distance from the camera [min, max]
    tilt_deg: float = MISSING              # max rotation about the board's x and y axes
    roll_deg: float = MISSING              # max rotation about the optical axis
    blur_sigma_px: list[float] = MISSING   # Gaussian optical blur [min, max], drawn per view
    noise_sigma: float = MISSING           # sensor noise, grey levels
    gain: list[float] = MISSING            # global exposure [min, max], drawn per view
    vignetting: float = MISSING            # brightness fall-off at the image corners
    texture_px_per_square: int = MISSING   # resolution of the board texture the rays sample
    margin_squares: float = MISSING        # white border around the printed board, in squares


@dataclass
class CalibrationConfig:
    """params.yaml ``calibration``: the schema of the calibration stage (see there for values)."""

    seed: int = MISSING
    images: str = MISSING                  # "synthetic" or a folder of real photos
    out_images: str = MISSING
    out_camera: str = MISSING
    metrics: str = MISSING
    pattern: list[int] = MISSING           # inner corners (columns, rows)
    square_mm: float = MISSING
    n_views: int = MISSING
    min_views: int = MISSING
    truth: str = MISSING                   # the published camera (lab.papers.CAMERAS) the synthetic photos are rendered with
    render: RenderConfig = MISSING

    def __post_init__(self):
        if self.truth not in CAMERAS:
            raise ValueError(f"truth must name a published camera ({', '.join(sorted(CAMERAS))}), got {self.truth!r}")


def truth_camera(name: str) -> CameraModel:
    """The published camera ``name`` (``calibration.truth``, :func:`lab.papers.camera_params`),
    validated as a :class:`~lab.camera.LensParams` (every distortion term given).

    >>> truth_camera("p2_table1").fx
    1385.42
    """
    lens = load_config(LensParams, camera_params(name), section=f"lab.papers camera {name!r}")
    return CameraModel.from_params(lens)


# --------------------------------------------------------------------------- board
def board_points(pattern: tuple[int, int], square_mm: float) -> np.ndarray:
    """Inner-corner coordinates on the board plane.

    pattern : (columns, rows) of inner corners; returns (columns*rows, 3) float32, metres,
    in OpenCV's corner order (row by row), z = 0.

    >>> board_points((3, 2), 10.0)[:4].tolist()
    [[0.0, 0.0, 0.0], [0.009999999776482582, 0.0, 0.0], [0.019999999552965164, 0.0, 0.0], [0.0, 0.009999999776482582, 0.0]]
    """
    cols, rows = pattern
    grid = np.zeros((rows * cols, 3), np.float32)
    grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * (square_mm / 1000.0)
    return grid


# --------------------------------------------------------------------------- rendering
@dataclass
class RenderedView:
    """One synthetic photo and its truth.

    image : (H, W) uint8 grey; rvec, tvec : board pose in the camera frame (m);
    corners : (N, 2) float, pixels, the true projections of the inner corners.
    """

    image: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    corners: np.ndarray


def _normalized_grid(camera: CameraModel) -> np.ndarray:
    """Undistorted normalised coordinates (x, y) of every pixel centre: (H, W, 2)."""
    w, h = camera.image_size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    norm = cv2.undistortPoints(pix, camera.K, camera.dist, criteria=criteria)
    return norm.reshape(h, w, 2)


def _board_texture(pattern: tuple[int, int], px_per_square: int, margin_squares: float) -> np.ndarray:
    """A chessboard with ``pattern`` inner corners and a white margin, as a float image."""
    cols, rows = pattern
    nx, ny = cols + 1, rows + 1  # squares
    m = int(round(margin_squares * px_per_square))
    tex = np.full((ny * px_per_square + 2 * m, nx * px_per_square + 2 * m), 1.0, np.float32)
    iy, ix = np.mgrid[0:ny, 0:nx]
    for y, x in zip(iy[(iy + ix) % 2 == 0], ix[(iy + ix) % 2 == 0]):
        tex[m + y * px_per_square : m + (y + 1) * px_per_square, m + x * px_per_square : m + (x + 1) * px_per_square] = 0.0
    return tex


def _random_pose(rng: np.random.Generator, camera: CameraModel, objp: np.ndarray, extent: np.ndarray,
                 render: RenderConfig):
    """Draw a board pose whose board (with margin) lies fully inside the image."""
    w, h = camera.image_size
    dmin, dmax = render.distance_m
    tilt, roll = np.radians(render.tilt_deg), np.radians(render.roll_deg)
    centre = objp[:, :2].mean(axis=0)
    for _ in range(1000):
        ang = np.array([rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt), rng.uniform(-roll, roll)])
        R = cv2.Rodrigues(np.array([ang[0], 0, 0]))[0] @ cv2.Rodrigues(np.array([0, ang[1], 0]))[0]
        R = R @ cv2.Rodrigues(np.array([0, 0, ang[2]]))[0]
        z = rng.uniform(dmin, dmax)
        # aim the board centre at a random pixel, so that views cover the whole frame
        target = np.array([rng.uniform(0.15, 0.85) * w, rng.uniform(0.15, 0.85) * h])
        ray = np.linalg.solve(camera.K, np.array([target[0], target[1], 1.0]))
        t = ray / ray[2] * z - R @ np.array([centre[0], centre[1], 0.0])
        rvec = cv2.Rodrigues(R)[0].ravel()
        outline, _ = cv2.projectPoints(extent, rvec, t, camera.K, camera.dist)
        outline = outline.reshape(-1, 2)
        if (outline.min(axis=0) > 2).all() and (outline[:, 0] < w - 3).all() and (outline[:, 1] < h - 3).all():
            return rvec, t
    raise RuntimeError("could not place the board inside the image; check render.distance_m")


def render_view(
    camera: CameraModel,
    rvec: np.ndarray,
    tvec: np.ndarray,
    *,
    pattern: tuple[int, int],
    square_mm: float,
    rng: np.random.Generator,
    render: RenderConfig,
    grid: np.ndarray | None = None,
) -> RenderedView:
    """Render one photo of the board at pose (rvec, tvec) through ``camera``.

    Every pixel's ray (undistorted with OpenCV) is intersected with the board plane and
    the board's texture is sampled there (8x supersampled, box filtered), so the picture
    is the distorted view a real lens would give. Then blur, exposure, vignetting, noise.
    """
    grid = _normalized_grid(camera) if grid is None else grid
    h, w = grid.shape[:2]
    square = square_mm / 1000.0
    R = cv2.Rodrigues(np.asarray(rvec, float))[0]
    t = np.asarray(tvec, float).ravel()
    # plane z_b = 0: camera point X_c = R X_b + t  =>  [x y 1]^T ~ [r1 r2 t] [X Y 1]^T
    H = np.column_stack([R[:, 0], R[:, 1], t])
    Hinv = np.linalg.inv(H)
    ones = np.ones((h, w, 1))
    rays = np.concatenate([grid, ones], axis=2) @ Hinv.T
    bx, by = rays[..., 0] / rays[..., 2], rays[..., 1] / rays[..., 2]
    # texture in board metres -> texture pixels
    px_per_square, margin = render.texture_px_per_square, render.margin_squares
    tex = _board_texture(pattern, px_per_square, margin)
    scale = px_per_square / square
    off = margin * px_per_square + px_per_square  # first inner corner sits one square in
    map_x = (bx * scale + off - 0.5).astype(np.float32)
    map_y = (by * scale + off - 0.5).astype(np.float32)
    # area sampling: low-pass the texture to about one output pixel before sampling
    step = float(np.median(np.hypot(np.diff(map_x[::16], axis=1), np.diff(map_y[::16], axis=1))))
    if step > 1.5:
        k = step / 2.0
        tex = cv2.GaussianBlur(tex, (0, 0), sigmaX=k)
    img = cv2.remap(tex, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.55)
    img = img * 0.8 + 0.1  # black is not 0, white not 1: printed paper under light
    sigma = rng.uniform(*render.blur_sigma_px)
    img = cv2.GaussianBlur(img, (0, 0), sigmaX=sigma)
    gain = rng.uniform(*render.gain)
    yy, xx = np.mgrid[0:h, 0:w]
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    direction = rng.uniform(-1, 1, size=2)
    light = 1.0 - render.vignetting * r2 + 0.1 * (direction[0] * (xx / w - 0.5) + direction[1] * (yy / h - 0.5))
    img = img * gain * light * 255.0
    img = img + rng.normal(0.0, render.noise_sigma, size=img.shape)
    image = np.clip(np.round(img), 0, 255).astype(np.uint8)
    corners, _ = cv2.projectPoints(board_points(pattern, square_mm), np.asarray(rvec, float), t, camera.K, camera.dist)
    return RenderedView(image=image, rvec=np.asarray(rvec, float), tvec=t, corners=corners.reshape(-1, 2))


def render_views(
    camera: CameraModel,
    *,
    pattern: tuple[int, int],
    square_mm: float,
    n_views: int,
    seed: int,
    render: RenderConfig,
    progress: bool = True,
) -> list[RenderedView]:
    """Render ``n_views`` synthetic chessboard photos of ``camera`` at random poses."""
    rng = np.random.default_rng(seed)
    grid = _normalized_grid(camera)
    cols, rows = pattern
    sq = square_mm / 1000.0
    # the board's outline, margin included, must stay in the picture
    extent = np.array([[-2 * sq, -2 * sq, 0], [(cols + 1) * sq, -2 * sq, 0],
                       [(cols + 1) * sq, (rows + 1) * sq, 0], [-2 * sq, (rows + 1) * sq, 0]], np.float64)
    objp = board_points(pattern, square_mm)
    views = []
    for _ in tqdm(range(n_views), desc="rendering chessboards", disable=not progress):
        rvec, tvec = _random_pose(rng, camera, objp, extent, render)
        views.append(render_view(camera, rvec, tvec, pattern=pattern, square_mm=square_mm, rng=rng, render=render, grid=grid))
    return views


# --------------------------------------------------------------------------- detection
def detect_corners(image: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """Inner chessboard corners with sub-pixel refinement, or None if no board is found.

    image : (H, W) uint8 grey or (H, W, 3) BGR; returns (columns*rows, 2) float32, pixels.
    """
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(grey, tuple(pattern), flags=flags)
    if not found:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    corners = cv2.cornerSubPix(grey, corners, (7, 7), (-1, -1), criteria)
    return corners.reshape(-1, 2)


def match_corner_order(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Return ``found`` in the order of ``truth`` (OpenCV may report a board reversed).

    found, truth : (N, 2) pixels; the board's 180-degree ambiguity reverses the list.
    """
    direct = np.linalg.norm(found - truth, axis=1).mean()
    flipped = np.linalg.norm(found[::-1] - truth, axis=1).mean()
    return found if direct <= flipped else found[::-1]


def read_images(folder: str | os.PathLike) -> list[tuple[str, np.ndarray]]:
    """Read every image of ``folder`` (sorted by name) as grey; unreadable files raise."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: not a folder of chessboard photos")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    out = []
    for p in files:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CalibrationError(f"{p}: cannot be read as an image")
        out.append((p.name, img))
    return out


# --------------------------------------------------------------------------- calibration
@dataclass
class CalibrationResult:
    """What ``cv2.calibrateCamera`` recovered, with the views it used."""

    camera: CameraModel
    rms_px: float
    views: list[str]
    per_view_rms_px: list[float]
    skipped: list[str]
    corners: list[np.ndarray] = field(repr=False)       # detected, per view, (N, 2)
    reprojected: list[np.ndarray] = field(repr=False)   # reprojected, per view, (N, 2)
    pattern: tuple[int, int]
    square_mm: float

    def to_dict(self) -> dict:
        return {
            **self.camera.to_dict(),
            "rms_px": self.rms_px,
            "pattern": list(self.pattern),
            "square_mm": self.square_mm,
            "views": self.views,
            "per_view_rms_px": self.per_view_rms_px,
            "skipped": self.skipped,
        }

    def save(self, path: str | os.PathLike, **extra) -> Path:
        """Write ``camera.json`` atomically (K, dist, image_size, RMS, per-view error)."""
        d = self.to_dict()
        d.pop("K"), d.pop("dist"), d.pop("image_size")
        return save_camera(path, self.camera, **{**d, **extra})


def calibrate(
    images: Sequence[tuple[str, np.ndarray]],
    *,
    pattern: tuple[int, int],
    square_mm: float,
    min_views: int,
    progress: bool = True,
) -> CalibrationResult:
    """Detect corners in named grey images and calibrate with OpenCV.

    A photo where no board is found is named in a warning and skipped. Fewer than
    ``min_views`` usable photos, or photos of different sizes, raise
    :class:`CalibrationError` naming them.
    """
    sizes: dict[tuple[int, int], list[str]] = {}
    for name, img in images:
        sizes.setdefault((img.shape[1], img.shape[0]), []).append(name)
    if len(sizes) > 1:
        desc = "; ".join(f"{w}x{h}: {', '.join(n[:5])}{' ...' if len(n) > 5 else ''}" for (w, h), n in sizes.items())
        raise CalibrationError(f"images of different sizes cannot be calibrated together ({desc})")
    if not images:
        raise CalibrationError("no images to calibrate from")
    size = next(iter(sizes))
    objp = board_points(pattern, square_mm)
    names, img_pts, skipped = [], [], []
    for name, img in tqdm(images, desc="detecting corners", disable=not progress):
        corners = detect_corners(img, pattern)
        if corners is None:
            warnings.warn(f"{name}: no {pattern[0]}x{pattern[1]} chessboard found; skipped", stacklevel=2)
            skipped.append(name)
            continue
        names.append(name)
        img_pts.append(corners.astype(np.float32))
    if len(names) < min_views:
        raise CalibrationError(
            f"only {len(names)} usable views (need {min_views}); no board found in: {', '.join(skipped) or 'none'}"
        )
    obj_pts = [objp] * len(names)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj_pts, img_pts, size, None, None, criteria=criteria)
    reproj, per_view = [], []
    for objp_i, pts, r, t in zip(obj_pts, img_pts, rvecs, tvecs):
        proj, _ = cv2.projectPoints(objp_i, r, t, K, dist)
        proj = proj.reshape(-1, 2)
        reproj.append(proj)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj - pts) ** 2, axis=1)))))
    camera = CameraModel(K=K, dist=dist.ravel()[:5], image_size=size)
    return CalibrationResult(
        camera=camera, rms_px=float(rms), views=names, per_view_rms_px=per_view, skipped=skipped,
        corners=img_pts, reprojected=reproj, pattern=tuple(pattern), square_mm=float(square_mm),
    )


def calibrate_folder(folder: str | os.PathLike, **kwargs) -> CalibrationResult:
    """:func:`calibrate` on every photo of ``folder``."""
    return calibrate(read_images(folder), **kwargs)


def corner_detection_errors(photos: Sequence[tuple[str, np.ndarray]], views: Sequence[RenderedView], *,
                            pattern: tuple[int, int]) -> tuple[np.ndarray, dict[str, float]]:
    """How far the detected corners lie from the true ones, on rendered photos.

    photos : (name, image) as :func:`read_images` gives them, in the order of ``views``.
    Returns (per-corner error (N,) px, {mean_px, rmse_px, p99_px}); boards not found are left out.
    """
    if len(photos) != len(views):
        raise ValueError(f"{len(photos)} photos for {len(views)} rendered views")
    errs = []
    for (_name, img), v in zip(photos, views):
        found = detect_corners(img, pattern)
        if found is not None:
            errs.append(match_corner_order(found, v.corners) - v.corners)
    if not errs:
        raise CalibrationError("no board was found in any rendered photo")
    e = np.linalg.norm(np.concatenate(errs), axis=1)
    return e, {"mean_px": float(e.mean()), "rmse_px": float(np.sqrt((e**2).mean())), "p99_px": float(np.percentile(e, 99))}


def relative_errors(recovered: CameraModel, truth: CameraModel) -> dict[str, float]:
    """Relative error of fx, fy, cx, cy of ``recovered`` against ``truth`` (fractions)."""
    return {k: abs(getattr(recovered, k) - getattr(truth, k)) / abs(getattr(truth, k)) for k in ("fx", "fy", "cx", "cy")}


# --------------------------------------------------------------------------- command line
def _pattern(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"pattern must look like 9x6, got {text!r}") from None
    return cols, rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--images", required=True, help="folder of chessboard photos")
    parser.add_argument("--pattern", type=_pattern, help="inner corners, COLSxROWS (default: params.yaml calibration.pattern)")
    parser.add_argument("--square-mm", type=float, help="side of one square in mm (default: calibration.square_mm)")
    parser.add_argument("--min-views", type=int, help="fewest usable photos (default: calibration.min_views)")
    parser.add_argument("--out", required=True, help="camera.json to write")


def main(args: argparse.Namespace) -> int:
    from .params import load_config

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = load_config(CalibrationConfig, None, section="calibration")
    pattern = args.pattern or tuple(cfg.pattern)
    square_mm = cfg.square_mm if args.square_mm is None else args.square_mm
    min_views = cfg.min_views if args.min_views is None else args.min_views
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            result = calibrate_folder(args.images, pattern=pattern, square_mm=square_mm,
                                      min_views=min_views, progress=False)
        except CalibrationError as exc:
            for w in caught:
                print(f"warning: {w.message}", file=sys.stderr)
            print(f"calibrate: {exc}", file=sys.stderr)
            return 1
    for w in caught:
        print(f"warning: {w.message}", file=sys.stderr)
    result.save(args.out, source=str(args.images))
    np.set_printoptions(precision=3, suppress=True)
    print(f"views used: {len(result.views)} (skipped {len(result.skipped)})")
    print(f"RMS reprojection error: {result.rms_px:.4f} px")
    print("K =")
    print(result.camera.K)
    print("dist (k1 k2 p1 p2 k3) =", result.camera.dist)
    print(f"wrote {args.out}")
    return 0


# --------------------------------------------------------------------------- the stage's steps
__all__ += ["write_views", "stage_photos", "parameter_table", "stage_metrics"]

#: the rows of :func:`parameter_table`: intrinsics, then distortion (k1 k2 p1 p2 k3)
PARAMETER_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def write_views(views: Sequence[RenderedView], folder: str | os.PathLike) -> Path:
    """Write rendered photos as ``view_00.png``, ``view_01.png`` ... into ``folder``, which is
    replaced as a whole (written to a temporary folder first, then renamed)."""
    from .io import atomic_dir

    with atomic_dir(folder) as tmp:
        for i, v in enumerate(views):
            if not cv2.imwrite(str(tmp / f"view_{i:02d}.png"), v.image):
                raise CalibrationError(f"{folder}: cannot write view {i}")
    return Path(folder)


def stage_photos(cfg: CalibrationConfig, truth: CameraModel, *, progress: bool = True
                 ) -> tuple[list[RenderedView] | None, str, list[tuple[str, np.ndarray]]]:
    """The calibration stage's photos: rendered from ``truth`` and written to
    ``cfg.out_images`` when ``cfg.images`` is ``"synthetic"``, else read from the folder
    ``cfg.images`` (``cfg.out_images`` is then made empty, as the stage's declared out).

    Returns (rendered views or None, the folder the photos were read from, the photos as
    :func:`read_images` gives them).
    """
    if cfg.images == "synthetic":
        views = render_views(truth, pattern=tuple(cfg.pattern), square_mm=cfg.square_mm, n_views=cfg.n_views,
                             seed=cfg.seed, render=cfg.render, progress=progress)
        write_views(views, cfg.out_images)
        photo_dir = cfg.out_images
    else:
        views = None
        Path(cfg.out_images).mkdir(parents=True, exist_ok=True)
        photo_dir = cfg.images
    return views, photo_dir, read_images(photo_dir)


def parameter_table(recovered: CameraModel, published: dict, truth: CameraModel | None = None):
    """P2's Table 1 beside the recovered intrinsics and distortion (a pandas DataFrame indexed
    by :data:`PARAMETER_NAMES`); with ``truth``, also the truth and the absolute and relative
    (%) errors of the recovered values."""
    import pandas as pd

    def values(c: CameraModel) -> list[float]:
        return [c.fx, c.fy, c.cx, c.cy, *c.dist[:5]]

    names = list(PARAMETER_NAMES)
    table = pd.DataFrame({"P2 Table 1": [published[k] for k in names], "recovered": values(recovered)}, index=names)
    if truth is not None:
        table.insert(1, "truth", values(truth))
        table["abs error"] = (table["recovered"] - table["truth"]).abs()
        table["rel error %"] = 100 * table["abs error"] / table["truth"].abs()
    return table


def stage_metrics(result: CalibrationResult, *, source: str, seconds: dict[str, float], machine: dict,
                  truth: CameraModel | None = None, corner_errors: dict[str, float] | None = None) -> dict:
    """The stage's ``metrics`` JSON: RMS, views used and skipped, where the photos came from,
    timings, the machine; with ``truth`` (synthetic photos), the relative errors of fx, fy,
    cx, cy and the corner-detection errors."""
    out = {"rms_px": result.rms_px, "n_views": len(result.views), "n_skipped": len(result.skipped),
           "source": source, "seconds": seconds, "machine": machine}
    if truth is not None:
        out["relative_error"] = relative_errors(result.camera, truth)
        out["corner_detection"] = corner_errors
    return out
