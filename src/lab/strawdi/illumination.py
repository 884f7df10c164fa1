"""Re-exposing a neutral render at P2's illumination levels (gain, gamma, white balance, noise)."""

from __future__ import annotations

from typing import Mapping

import cv2
import numpy as np

from .config import LightConfig

__all__ = ["ILLUMINATIONS", "kelvin_to_rgb", "apply_illumination", "mean_brightness"]

#: the three illumination levels of P2's Table 5, in canonical order (image ids use it)
ILLUMINATIONS: tuple[str, ...] = ("normal", "low", "high")


def kelvin_to_rgb(kelvin: float) -> np.ndarray:
    """(3,) RGB gains of a black body at ``kelvin`` K, normalised to green = 1.

    A fit of the Planckian locus in sRGB (after T. Helland): lower temperatures are
    redder, higher bluer.

    >>> r, g, b = kelvin_to_rgb(3000.0); bool(r > 1 > b)
    True
    """
    t = float(np.clip(kelvin, 1000, 40000)) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * np.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    rgb = np.clip(np.array([r, g, b], np.float32), 1, 255)
    return rgb / rgb[1]


def apply_illumination(
    image: np.ndarray, level: str, *, rng: np.random.Generator, light: Mapping[str, LightConfig]
) -> np.ndarray:
    """Re-expose a neutral render under one illumination level.

    ``out = clip(gain * (image/255) ** gamma * wb(T) / wb(5500 K) * 255 + noise)`` with the
    gain drawn in ``gain * (1 +- jitter)`` and noise = read noise (``noise_sigma`` grey
    levels) + photon noise (``shot_noise`` grey levels at full scale, ~sqrt(signal)).

    Parameters
    ----------
    image : (H, W, 3) uint8 RGB
    level : a key of ``light`` (params.yaml has the :data:`ILLUMINATIONS`)
    light : ``synth2.light`` of params.yaml, {level: LightConfig}

    Returns (H, W, 3) uint8 RGB.
    """
    if level not in light:
        raise ValueError(f"unknown illumination '{level}' (have: {', '.join(light)})")
    p = light[level]
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
    gain = p.gain * (1 + rng.uniform(-p.jitter, p.jitter))
    wb = kelvin_to_rgb(p.temperature_k) / kelvin_to_rgb(5500.0)
    # the exposure is a per-channel tone curve: tabulate it on the 256 input levels
    levels = np.power(np.arange(256, dtype=np.float64) / 255.0, p.gamma)
    curve = (gain * levels[None, :] * wb[:, None]).astype(np.float32)           # (3, 256)
    sigma = (np.sqrt(np.clip(curve, 0, 1)) * p.shot_noise + p.noise_sigma).astype(np.float32)
    mean = cv2.LUT(image, np.ascontiguousarray((curve * 255.0 + 0.5).T[None]))    # (H, W, 3) float32
    noise = rng.standard_normal(image.shape, dtype=np.float32)
    noise *= cv2.LUT(image, np.ascontiguousarray(sigma.T[None]))
    noise += mean
    np.clip(noise, 0, 255, out=noise)
    return noise.astype(np.uint8)


def mean_brightness(image: np.ndarray) -> float:
    """Mean Rec.601 luma of an (H, W, 3) uint8 RGB image, grey levels 0-255."""
    return float((image.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)).mean())

