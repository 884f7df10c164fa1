"""Light and camera: an exposure that hits a mean luma, white balance, blur, sensor noise, JPEG.

A neutral scene (display RGB, sRGB-like gamma 2.2) is taken to linear light, tinted by the
light's colour temperature, exposed by the gain that puts the picture's mean Rec.601 luma
at the level's target (P2's Table 5 lights: normal at the field photos' level, low and high
around it), passed through the camera's colour matrix (saturation) and back to display,
then blurred (focus, motion), given photon + read noise and compressed as JPEG.
"""

from __future__ import annotations

from typing import Mapping

import cv2
import numpy as np

from .config import CameraConfig, LightConfig
from .textures import uniform

__all__ = ["ILLUMINATIONS", "kelvin_to_rgb", "expose", "exposure_gain", "apply_illumination", "mean_brightness"]

#: the three illumination levels of P2's Table 5, in canonical order (image ids use it)
ILLUMINATIONS: tuple[str, ...] = ("normal", "low", "high")

_LUMA = np.array([0.299, 0.587, 0.114], np.float32)
_GAMMA = 2.2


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


def expose(image: np.ndarray, gain: float, *, tint=(1.0, 1.0, 1.0), saturation: float = 1.0) -> np.ndarray:
    """(H, W, 3) float32 display RGB 0-255: ``image`` (display RGB) exposed in linear light.

    ``lin = (image/255)^2.2 * gain * tint``, the colour matrix pulls each pixel towards its
    luminance by ``saturation`` (1 = unchanged), then ``255 * clip(lin, 0, 1)^(1/2.2)``.

    >>> float(expose(np.full((1, 1, 3), 100.0), 1.0)[0, 0, 0]).__round__(3)
    100.0
    """
    lin = np.power(np.clip(image, 0, None, dtype=np.float32) / np.float32(255), np.float32(_GAMMA))
    lin *= np.float32(gain) * np.asarray(tint, np.float32)
    if saturation != 1.0:
        y = (lin @ _LUMA)[..., None]
        lin = y + np.float32(saturation) * (lin - y)
    np.clip(lin, 0, 1, out=lin)
    return np.power(lin, np.float32(1 / _GAMMA)) * np.float32(255)


def exposure_gain(image: np.ndarray, target_luma: float, *, tint=(1.0, 1.0, 1.0), saturation: float = 1.0,
                  step: int = 4) -> float:
    """The gain with which :func:`expose` gives ``image`` a mean Rec.601 luma of ``target_luma``.

    Bisection on log-gain (the mean luma grows monotonically with the gain until it clips),
    on every ``step``-th pixel; the gain commutes with the tint and the colour matrix, so they
    are applied once. Raises ValueError for a target outside (0, 255).
    """
    if not 0 < target_luma < 255:
        raise ValueError(f"target luma must be in (0, 255), got {target_luma}")
    sub = np.clip(image[::step, ::step], 0, None).astype(np.float32)
    lin = np.power(sub / np.float32(255), np.float32(_GAMMA)) * np.asarray(tint, np.float32)
    if saturation != 1.0:
        y = (lin @ _LUMA)[..., None]
        lin = y + np.float32(saturation) * (lin - y)
    lin = lin.reshape(-1, 3)
    lo, hi = np.log(1 / 256), np.log(4096.0)
    for _ in range(20):
        mid = 0.5 * (lo + hi)
        disp = np.power(np.clip(lin * np.float32(np.exp(mid)), 0, 1), np.float32(1 / _GAMMA))
        if 255.0 * float((disp @ _LUMA).mean()) < target_luma:
            lo = mid
        else:
            hi = mid
    return float(np.exp(0.5 * (lo + hi)))


def _motion_kernel(length: float, angle: float) -> np.ndarray:
    n = max(1, int(np.ceil(length)) | 1)
    k = np.zeros((n, n), np.float32)
    c = n // 2
    d = np.array([np.cos(angle), np.sin(angle)]) * length / 2
    cv2.line(k, (int(round(c - d[0])), int(round(c - d[1]))), (int(round(c + d[0])), int(round(c + d[1]))), 1.0, 1)
    return k / k.sum()


def apply_illumination(scene: np.ndarray, level: str, *, rng: np.random.Generator,
                       light: Mapping[str, LightConfig], camera: CameraConfig) -> np.ndarray:
    """Shoot a neutral scene under one illumination level with the camera.

    Parameters
    ----------
    scene : (H, W, 3) float32 (or uint8) display RGB under neutral light
    level : a key of ``light`` (params.yaml has the :data:`ILLUMINATIONS`)
    light : ``synth2.light``, {level: LightConfig}; camera : ``synth2.camera``

    The colour temperature and the target luma (``target_luma * (1 +- jitter)``) are drawn
    per picture; the berry-plane defocus and the motion blur come first, then the exposure
    (:func:`exposure_gain`), the noise (read + photon) and the JPEG compression.

    Returns (H, W, 3) uint8 RGB.
    """
    if level not in light:
        raise ValueError(f"unknown illumination '{level}' (have: {', '.join(light)})")
    if scene.ndim != 3 or scene.shape[2] != 3:
        raise ValueError(f"scene must be (H, W, 3), got {scene.shape}")
    p = light[level]
    img = scene.astype(np.float32)
    sigma = uniform(rng, camera.berry_defocus_px)
    if sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    length = uniform(rng, camera.motion_blur_px)
    if length >= 1.5:
        img = cv2.filter2D(img, -1, _motion_kernel(length, rng.uniform(0, np.pi)))
    tint = kelvin_to_rgb(uniform(rng, p.temperature_k)) / kelvin_to_rgb(5500.0)
    target = p.target_luma * (1 + rng.uniform(-p.jitter, p.jitter))
    gain = exposure_gain(img, target, tint=tint, saturation=p.saturation)
    out = expose(img, gain, tint=tint, saturation=p.saturation)
    sigma_n = np.sqrt(out / 255.0) * p.shot_noise + p.noise_sigma
    out += rng.standard_normal(out.shape, dtype=np.float32) * sigma_n
    u8 = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    q = int(rng.integers(camera.jpeg_quality[0], camera.jpeg_quality[1] + 1))
    ok, buf = cv2.imencode(".jpg", u8[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, q])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])


def mean_brightness(image: np.ndarray) -> float:
    """Mean Rec.601 luma of an (H, W, 3) uint8 RGB image, grey levels 0-255."""
    return float((image.astype(np.float32) @ _LUMA).mean())
