"""The Dataset-1 notebook's remaining work: its ripeness, density-ceiling and visibility
tables, the depth-noise model curves it draws and the stage's closing checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ...camera import stereo_depth_sd
from ...papers import P1_PCW_TOLERANCES
from ...schema import CLASSES, KEYPOINT_NAMES, RIPENESS_TO_CLASS
from .berry import RIPENESS_STAGES
from .config import DensityConfig, SynthConfig, depth_focal_px
from .generate import LABEL_COLUMNS, SAMPLE_SUFFIXES
from .oracle import oracle_pcw, oracle_pcw_expected

__all__ = ["ripeness_table", "pcw_ceiling", "depth_noise_model", "keypoint_visibility", "check_dataset1"]


def ripeness_table(berries: pd.DataFrame) -> pd.DataFrame:
    """Berries per ripeness stage (every stage of :data:`RIPENESS_STAGES`, 0 if none) and the
    detection class each stage maps to. berries : one row per berry, column ``ripeness``."""
    return pd.DataFrame({"berries": berries.groupby("ripeness").size().reindex(RIPENESS_STAGES, fill_value=0),
                         "class": [CLASSES[RIPENESS_TO_CLASS[s]] for s in RIPENESS_STAGES]})


def pcw_ceiling(berries: pd.DataFrame, density: DensityConfig, thresholds=P1_PCW_TOLERANCES):
    """The density ceiling at P1's tolerances: ``(measured, expected, table)``, the oracle PCW
    of the generated berries (:func:`oracle_pcw`, true volume times the mean density), the same
    from the density distribution (:func:`oracle_pcw_expected`), both ``{tau: fraction}``, and
    the two side by side as a DataFrame."""
    emp = oracle_pcw(berries.volume_cm3, berries.density_g_cm3, mean_density=density.mean, thresholds=thresholds)
    exp = oracle_pcw_expected(density, thresholds)
    table = pd.DataFrame({"tau": list(emp), "oracle PCW (generated berries)": list(emp.values()),
                          "expected from the distribution": list(exp.values())})
    return emp, exp, table


def depth_noise_model(cfg: SynthConfig, z_from: float, z_to: float, n: int = 200):
    """``(z, sd, sd_quantised)``: the D435i depth-noise model on ``n`` distances from ``z_from``
    to ``z_to`` (m): :func:`lab.camera.stereo_depth_sd` (m) and with the depth's integer
    units added (``sqrt(sd^2 + q^2 / 12)``, q = ``depth_noise.unit_mm``)."""
    dn = cfg.depth_noise
    z = np.linspace(z_from, z_to, n)
    sd = stereo_depth_sd(z, focal_px=depth_focal_px(cfg), baseline=dn.baseline_m, subpixel=dn.subpixel)
    return z, sd, np.sqrt(sd**2 + (dn.unit_mm * 1e-3) ** 2 / 12)


def keypoint_visibility(berries: pd.DataFrame) -> pd.DataFrame:
    """Fraction of berries with each key-point outside (v=0), occluded (v=1), visible (v=2),
    one row per key-point; berries : columns ``v_<key-point name>``."""
    vis = pd.DataFrame({n: berries[f"v_{n}"].value_counts(normalize=True).reindex([0, 1, 2], fill_value=0)
                        for n in KEYPOINT_NAMES}).T
    vis.columns = ["v=0 outside", "v=1 occluded", "v=2 visible"]
    return vis


def check_dataset1(cfg: SynthConfig, summary: dict, stems: list, berries: pd.DataFrame, *, measured: dict,
                   expected: dict, study: dict, metrics: dict) -> None:
    """The stage's closing checks; AssertionError saying which otherwise.

    ``n_images`` samples, listed in ``stems`` (``index.json``), each with exactly its files
    (:data:`SAMPLE_SUFFIXES`) and nothing else in ``out_dir``; at least half the lower number
    of berries per image; every class present; weight = volume x density, 3-70 g; the oracle
    PCW (``measured``) within sampling error of the ``expected`` one at each tolerance; the
    simulated depth noise within 10 % of the model; the label arrays' 7 float64 columns; the
    metrics' berry count and a hole fraction in (0, 0.5).
    """
    if not len(stems) == cfg.n_images == summary["n_images"]:
        raise AssertionError(f"{len(stems)} stems, {summary['n_images']} images made, {cfg.n_images} asked for")
    files = {p.name for p in Path(cfg.out_dir).iterdir()}
    if files != {f"{s}{suf}" for s in stems for suf in SAMPLE_SUFFIXES} | {"index.json"}:
        raise AssertionError(f"{cfg.out_dir}: files other than each sample's {SAMPLE_SUFFIXES} and index.json")
    if not summary["n_berries"] >= cfg.n_images * cfg.berries_per_image[0] * 0.5:
        raise AssertionError(f"only {summary['n_berries']} berries in {cfg.n_images} images")
    if not all(v > 0 for v in summary["n_berries_per_class"].values()):
        raise AssertionError(f"a class has no berry: {summary['n_berries_per_class']}")
    if not np.allclose(berries.weight_g, berries.volume_cm3 * berries.density_g_cm3):
        raise AssertionError("weight is not volume x density")
    if not (3 < berries.weight_g.min() and berries.weight_g.max() < 70):
        raise AssertionError(f"weights {berries.weight_g.min()}..{berries.weight_g.max()} g outside 3..70 g")
    for t in P1_PCW_TOLERANCES:
        if not abs(measured[t] - expected[t]) < 0.1 + 2 / np.sqrt(len(berries)):
            raise AssertionError(f"oracle PCW@{t}: {measured[t]} measured, {expected[t]} expected")
    if not study["raw_rel_error"] < 0.1:  # simulated depth noise follows z^2 s / (f B)
        raise AssertionError(f"simulated depth noise {study['raw_rel_error']:.1%} off the model")
    label = np.load(Path(cfg.out_dir) / f"{stems[0]}_label.npy")
    if not (label.shape[1] == len(LABEL_COLUMNS) and label.dtype == np.float64):
        raise AssertionError(f"{stems[0]}_label.npy: shape {label.shape}, {label.dtype}")
    if not (metrics["n_berries"] == summary["n_berries"] and 0 < metrics["depth_hole_fraction"] < 0.5):
        raise AssertionError(f"metrics: {metrics['n_berries']} berries, hole fraction {metrics['depth_hole_fraction']}")
