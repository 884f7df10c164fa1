"""Feature-extraction speed: per-step shares in one process, then the parallel pass with I/O."""

from __future__ import annotations

import dataclasses
import os
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from ..datasets import dataset1_stems, read_dataset1_sample
from ..report import machine_line
from .config import WeightConfig
from .data import berry_instances, extract_one
from .features import SkipBerry, berry_core

__all__ = ["benchmark_features"]


def benchmark_features(cfg: WeightConfig) -> dict[str, Any]:
    """Feature-extraction speed on the first images of ``cfg.data_dir`` holding at least
    ``cfg.benchmark_berries`` berries (truth masks).

    Single-process pass: per-step shares (revolution = the solid of revolution, cloud =
    back-projection + outlier removal, hull, PCA, other = box/mask/histogram), berries/s (file
    reading and the noise sweeps excluded; ``single_process_berries_per_s`` over the wall time, as
    the stage reports it, and ``single_process_cpu_berries_per_s`` over the process's CPU time,
    which other jobs sharing the cores inflate less). Then a
    ``cfg.n_jobs``-process pass over the same images including file reading.
    """
    import multiprocessing as mp

    camera = dataclasses.asdict(cfg.camera)
    samples, n = [], 0
    for s in dataset1_stems(cfg.data_dir):
        smp = read_dataset1_sample(cfg.data_dir, s, camera=camera, rgb=False)
        masks, _ = berry_instances(smp, instances=None, match_iou=cfg.match_iou, score_min=cfg.score_min)
        samples.append((smp, masks))
        n += len(masks)
        if n >= cfg.benchmark_berries:
            break
    rng = np.random.default_rng(cfg.seed)
    tot = {"revolution": 0.0, "cloud": 0.0, "hull": 0.0, "pca": 0.0, "other": 0.0}
    done = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for smp, masks in samples:
        for _, m, kp in masks:
            try:
                _, _, _, tm = berry_core(smp.depth, m, smp.camera, cfg.features, rng, rev=cfg.revolution, keypoints=kp)
            except SkipBerry:
                continue
            done += 1
            for k in tot:
                tot[k] += tm[k]
    wall1, cpu1 = time.perf_counter() - t0, time.process_time() - c0
    gt_cfg = dataclasses.replace(cfg, masks="gt")
    jobs = [(gt_cfg, smp.stem, None, False) for smp, _ in samples]
    t1 = time.perf_counter()
    if cfg.n_jobs > 1:
        with ProcessPoolExecutor(max_workers=cfg.n_jobs, mp_context=mp.get_context("fork")) as ex:
            res = list(ex.map(extract_one, jobs, chunksize=2))
    else:
        res = [extract_one(j) for j in jobs]
    wall2 = time.perf_counter() - t1
    n2 = sum(len(r[0]) for r in res)
    core = sum(tot.values()) or 1.0
    return {
        "machine": machine_line(),
        "load_average_1min": float(os.getloadavg()[0]) if hasattr(os, "getloadavg") else float("nan"),
        "berries": done,
        "single_process_berries_per_s": done / wall1 if wall1 else float("nan"),
        "single_process_cpu_berries_per_s": done / cpu1 if cpu1 else float("nan"),
        "share_revolution_pct": 100 * tot["revolution"] / core,
        "share_cloud_pct": 100 * tot["cloud"] / core,
        "share_hull_pct": 100 * tot["hull"] / core,
        "share_pca_pct": 100 * tot["pca"] / core,
        "share_other_pct": 100 * tot["other"] / core,
        "ms_per_berry": 1000 * core / max(done, 1),
        "n_jobs": cfg.n_jobs,
        "parallel_berries_per_s_with_io": n2 / wall2 if wall2 else float("nan"),
    }
