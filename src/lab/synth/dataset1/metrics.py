"""The stage's measurements: the depth-noise study, the hole fraction and the metrics record."""

from __future__ import annotations

import os

import numpy as np

from ...camera import stereo_depth_sd
from ...datasets import dataset1_stems, read_dataset1_sample
from .config import SynthConfig, depth_focal_px
from .depth import depth_noise

__all__ = ["NOISE_STUDY_Z_M", "HOLE_FRACTION_IMAGES", "depth_noise_study", "hole_fraction", "stage_metrics"]

#: distances of the flat planes of :func:`depth_noise_study`, m
NOISE_STUDY_Z_M: tuple[float, ...] = tuple(float(z) for z in np.linspace(0.2, 2.0, 19))
_NOISE_STUDY_PX = 200  # each plane is 200 x 200 pixels

#: :func:`hole_fraction` averages over the first this many images
HOLE_FRACTION_IMAGES = 20


def depth_noise_study(cfg: SynthConfig, *, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Std of :func:`~lab.synth.dataset1.depth_noise` on flat planes at :data:`NOISE_STUDY_Z_M`.

    Returns z (m), raw_sd (unquantised, m), quantised_sd (error of the quantised depth over a
    plane at every sub-mm offset, m), model_sd (``stereo_depth_sd``, m) and raw_rel_error
    (max over z of |raw_sd - model_sd| / model_sd).
    """
    dn, f = cfg.depth_noise, depth_focal_px(cfg)
    zs = np.array(NOISE_STUDY_Z_M)
    shape = (_NOISE_STUDY_PX, _NOISE_STUDY_PX)
    raw = np.array([
        depth_noise(np.full(shape, z), rng=rng, subpixel=dn.subpixel, focal_px=f, baseline_m=dn.baseline_m,
                    unit_mm=None).std()
        for z in zs
    ])
    qua = []
    for z in zs:
        zt = z + rng.uniform(-5e-4, 5e-4, shape)
        noisy = depth_noise(zt, rng=rng, subpixel=dn.subpixel, focal_px=f, baseline_m=dn.baseline_m, unit_mm=dn.unit_mm)
        qua.append((noisy - zt).std())
    model = stereo_depth_sd(zs, focal_px=f, baseline=dn.baseline_m, subpixel=dn.subpixel)
    return {
        "z": zs,
        "raw_sd": raw,
        "quantised_sd": np.array(qua),
        "model_sd": model,
        "raw_rel_error": float(np.max(np.abs(raw - model) / model)),
    }


def hole_fraction(out_dir: str | os.PathLike) -> float:
    """Mean fraction of depth holes (0) over the first :data:`HOLE_FRACTION_IMAGES` images of ``out_dir``."""
    stems = dataset1_stems(out_dir)[:HOLE_FRACTION_IMAGES]
    return float(np.mean([np.mean(read_dataset1_sample(out_dir, s, rgb=False).depth == 0) for s in stems]))


def stage_metrics(summary: dict, *, oracle: dict[float, float], depth_hole_fraction: float) -> dict:
    """``reports/metrics/00_synthesize_dataset1.json`` from a :func:`~lab.synth.dataset1.generate_dataset1`
    summary, the measured oracle PCW ({tau: fraction}) and the hole fraction."""
    import pandas as pd

    w = pd.DataFrame(summary["berries"])["weight_g"]
    return {
        "n_images": summary["n_images"],
        "n_berries": summary["n_berries"],
        "n_berries_pluckable": summary["n_berries_per_class"]["pluckable"],
        "n_berries_unpluckable": summary["n_berries_per_class"]["unpluckable"],
        **{f"n_berries_{s}": int(v) for s, v in summary["n_berries_per_stage"].items()},
        "s_per_image": summary["s_per_image"],
        "weight_g_mean": float(w.mean()),
        "weight_g_min": float(w.min()),
        "weight_g_max": float(w.max()),
        **{f"oracle_pcw_at_{t:.2f}": v for t, v in oracle.items()},
        "depth_hole_fraction": float(depth_hole_fraction),
    }
