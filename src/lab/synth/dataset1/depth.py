"""D435i depth model: stereo noise (:func:`lab.camera.stereo_depth_sd`) and holes.

Stereo RMS error ``sigma_z = z^2 s / (f B)`` (Intel, "Tuning depth cameras for best
performance", D400 series), quantised to the depth unit; holes (0) in the stereo occlusion
shadow left of foreground objects, at depth discontinuities, on specular spots and by
random dropout.
"""

from __future__ import annotations

import numpy as np

from ...camera import stereo_depth_sd
from .config import DepthNoiseConfig

__all__ = ["depth_noise", "depth_holes"]


def depth_noise(
    z_m: np.ndarray,
    *,
    rng: np.random.Generator,
    subpixel: float,
    focal_px: float,
    baseline_m: float,
    unit_mm: float | None,
) -> np.ndarray:
    """Add D435i stereo noise to a clean depth map.

    z_m : (H, W) float, m (inf/0 = nothing). Returns float m with Gaussian noise of std
    :func:`lab.camera.stereo_depth_sd`, quantised to ``unit_mm`` (None: not quantised);
    invalid stays 0.

    >>> z = depth_noise(np.array([[0.5, np.inf]]), rng=np.random.default_rng(0), subpixel=0.08,
    ...                 focal_px=612.41, baseline_m=0.05, unit_mm=1.0)
    >>> (z * 1000).round(6).tolist()
    [[500.0, 0.0]]
    """
    z = np.asarray(z_m, dtype=float)
    ok = np.isfinite(z) & (z > 0)
    out = np.zeros_like(z)
    zz = z[ok]
    sig = stereo_depth_sd(zz, focal_px=focal_px, baseline=baseline_m, subpixel=subpixel)
    noisy = zz + rng.standard_normal(zz.shape) * sig
    if unit_mm:
        q = unit_mm * 1e-3
        noisy = np.round(noisy / q) * q
    out[ok] = noisy
    return out


def depth_holes(
    z_m: np.ndarray,
    *,
    rng: np.random.Generator,
    noise: DepthNoiseConfig,
    focal_px: float,
    specular: np.ndarray | None,
) -> np.ndarray:
    """Where a D435i returns no depth. z_m : (H, W) clean depth, m. Returns (H, W) bool (True = hole).

    noise : ``params.synth.depth_noise``; focal_px : the depth focal length, px.

    - stereo occlusion (``noise.stereo_shadow``): a surface seen by the left (reference)
      imager but hidden from the right one, ``B`` to its right: pixel x (depth z) is
      shadowed when some pixel to its right lands left of it in the right image
      (x' - fB/z' < x - fB/z) -- the band left of every foreground edge,
      ``f B (1/z_near - 1/z_far)`` pixels wide;
    - depth discontinuities (jump > ``edge_jump_m`` to a 4-neighbour), with prob. ``edge_hole_p``;
    - specular spots (``specular`` > ``specular_threshold``) with prob. ``specular_hole_p``;
    - random dropout, and anything outside [min_range_m, max_range_m].
    """
    baseline_m = noise.baseline_m
    z = np.where(np.isfinite(z_m) & (z_m > 0), z_m, np.inf)
    h, w = z.shape
    holes = ~((z >= noise.min_range_m) & (z <= noise.max_range_m))
    if noise.stereo_shadow:
        disp = np.where(np.isfinite(z), focal_px * baseline_m / np.where(np.isfinite(z), z, 1.0), 0.0)
        xr = np.arange(w)[None, :] - disp
        # minimum of xr over the pixels strictly to the right
        rmin = np.minimum.accumulate(xr[:, ::-1], axis=1)[:, ::-1]
        right_min = np.concatenate([rmin[:, 1:], np.full((h, 1), np.inf)], axis=1)
        holes |= right_min < xr - 0.5
    zc = np.where(np.isfinite(z), z, 1e3)
    edge = np.zeros_like(holes)
    dx = np.abs(np.diff(zc, axis=1)) > noise.edge_jump_m
    dy = np.abs(np.diff(zc, axis=0)) > noise.edge_jump_m
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    holes |= edge & (rng.random(z.shape) < noise.edge_hole_p)
    if specular is not None:
        holes |= (specular > noise.specular_threshold) & (rng.random(z.shape) < noise.specular_hole_p)
    holes |= rng.random(z.shape) < noise.dropout_p
    return holes
