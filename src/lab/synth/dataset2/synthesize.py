"""Writing Dataset-2: the real annotations in, PNG + JSON per light and ``index.json`` out.

Output layout (the COMMON.md contract)::

    <out>/img/<stem>_<light>.png      RGB, the source picture's size
    <out>/json/<stem>_<light>.json    the source dict, file_name "img/<stem>_<light>.png"
                                      (relative to <out>), plus "illumination",
                                      "source_file_name" (the original absolute path)
                                      and "source_image_id"
    <out>/index.json                  one row per image, counts, attribution, parameters
                                      (no timings: the folder is a DVC output)
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing as mp
import os
import re
import time
import zlib
from dataclasses import replace
from pathlib import Path, PurePosixPath

import cv2
import numpy as np

from ...datasets import junk_counts, load_sdi
from ...io import atomic_dir, write_json
from ...params import to_dict
from ...schema import PLUCKABLE, UNPLUCKABLE
from .config import Synth2Config
from .illumination import ILLUMINATIONS, apply_illumination, mean_brightness
from .occlusion import keypoints_drawn_visible, occluder_coverage
from .realism import REAL_STRAWDI_PHOTOS, picture_statistics, realism_summary
from .picture import render_scene

__all__ = ["ATTRIBUTION", "read_sdi_annotations", "render_source", "synthesize_dataset2", "dataset2_summary"]

#: what every product of the annotations must carry (CC-BY-NC-SA)
ATTRIBUTION = (
    "Berry layouts (polygons, key-points, classes) from the StrawDI_Db1 test-split key-point "
    "annotations of Tafuro, Adewumi, Parsa, Amir, Debnath, 'Strawberry picking point "
    "localization ripeness and weight estimation', ICRA 2022, pp. 2295-2302 "
    "(github.com/imanlab/strawberry-pp-w-r-dataset), licensed CC-BY-NC-SA; the rendered "
    "pictures are a derived work under the same licence."
)

_TIMING_KEYS = ("render_s", "seconds", "cpu_seconds")


def _natural_key(name: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name))


def read_sdi_annotations(path: str | os.PathLike) -> tuple[list[dict], dict[str, int]]:
    """The StrawDI key-point JSONs of a ``.zip`` or folder, through :mod:`lab.datasets`' one
    reader (:func:`lab.datasets.load_sdi` with ``as_stored``: its junk rule), each validated and
    returned unchanged, sorted here into natural order of the image stem (``9.png`` before
    ``10.png``: Dataset-2's image ids follow it; the reader's order is the member names').

    Returns ``(records, skipped)``, skipped = ``{"macosx": n, "ds_store": n, "appledouble": n}``.
    Raises :class:`lab.datasets.AnnotationError` (a ValueError) naming the bad file.
    """
    read = load_sdi(path, as_stored=True)
    records = sorted(read.records, key=lambda r: _natural_key(_stem(r)))
    return records, junk_counts(read.junk)


def _stem(record: dict) -> str:
    return PurePosixPath(str(record["file_name"]).replace("\\", "/")).stem


def _png_flags(level: int) -> list[int]:
    # Huffman-only deflate: as small as the default strategy on noisy pictures, ~2x faster
    return [cv2.IMWRITE_PNG_COMPRESSION, int(level), cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]


def _key(record: dict) -> int:
    return zlib.crc32(_stem(record).encode())


def render_source(record: dict, cfg: Synth2Config):
    """The neutral :class:`~lab.synth.dataset2.picture.Scene` (picture and label maps) the stage
    renders for one source ``record``: its draws derive from (``cfg.seed``, the file stem)."""
    rng = np.random.default_rng([int(cfg.seed), _key(record), 0])
    return render_scene(record, rng=rng, render=cfg.render, camera=cfg.camera)


def _render_one(job: dict) -> list[dict]:
    """Render one source layout at every requested light, write PNG + JSON; return rows."""
    cv2.setNumThreads(1)
    rec, out, seed = job["record"], Path(job["out"]), int(job["cfg"].seed)
    stem, key = _stem(rec), _key(rec)
    t0, c0 = time.perf_counter(), time.process_time()
    cfg = job["cfg"]
    scene = render_source(rec, cfg)
    t_render = time.perf_counter() - t0
    anns = rec["annotations"]
    n_hidden = sum(int(a["keypoints"][3 * j + 2]) == 1 for a in anns for j in range(5))
    shown = len(keypoints_drawn_visible(scene.part, scene.inst, anns))
    cover = occluder_coverage(scene.part, scene.inst, anns)
    rows = []
    for light in job["cfg"].illuminations:
        li = ILLUMINATIONS.index(light) if light in ILLUMINATIONS else len(ILLUMINATIONS)
        img = apply_illumination(scene.image, light, rng=np.random.default_rng([seed, key, 1 + li]),
                                 light=cfg.light, camera=cfg.camera)
        name = f"{stem}_{light}"
        rel_img = f"img/{name}.png"
        if not cv2.imwrite(str(out / rel_img), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), _png_flags(job["cfg"].png_compression)):
            raise OSError(f"{out / rel_img}: could not write PNG")
        d = {k: v for k, v in rec.items() if k != "annotations"}
        d.update(
            file_name=rel_img,
            image_id=int(job["index"]) * len(ILLUMINATIONS) + li,
            height=int(img.shape[0]),
            width=int(img.shape[1]),
            illumination=light,
            source_file_name=rec["file_name"],
            source_image_id=rec.get("image_id"),
            annotations=rec["annotations"],
        )
        (out / "json" / f"{name}.json").write_text(json.dumps(d))
        cats = [int(a["category_id"]) for a in rec["annotations"]]
        rows.append(
            {
                "stem": stem,
                "illumination": light,
                "image_id": d["image_id"],
                "file_name": rel_img,
                "json": f"json/{name}.json",
                "source_file_name": rec["file_name"],
                "n_berries": len(cats),
                "n_pluckable": cats.count(PLUCKABLE),
                "n_unpluckable": cats.count(UNPLUCKABLE),
                "mean_brightness": mean_brightness(img),
                "hidden_keypoints": n_hidden,
                "hidden_drawn_visible": shown,
                "occluded_berries": len(cover),
                "min_occluder_cover": min((c["covered"] for c in cover), default=1.0),
                "stats": picture_statistics(img, anns, first_id=0),  # P1's published JSONs as stored: ids from 0
                "render_s": t_render,
            }
        )
    # job totals (render + every light + writing) on the first row, 0 on the others
    rows[0]["seconds"], rows[0]["cpu_seconds"] = time.perf_counter() - t0, time.process_time() - c0
    for r in rows[1:]:
        r["seconds"] = r["cpu_seconds"] = 0.0
    return rows


def synthesize_dataset2(cfg: Synth2Config, *, progress: bool = True) -> dict:
    """Write semi-synthetic Dataset-2 from the real annotations (atomic: all or nothing).

    cfg : the ``synth2`` section (:class:`Synth2Config`): ``annotations`` (the StrawDI
    key-point ``.zip`` or folder), ``out_dir`` (replaced as a whole on success), ``seed``
    (every random draw derives from (seed, source file stem, light), so an image does not
    depend on ``limit``, ``workers`` or the other lights), ``illuminations`` (keys of
    ``light``), ``limit`` (the first source images in natural order; None = all),
    ``render``, ``light``, ``workers`` (processes, 1 = in this process), ``png_compression``.

    Returns the index (also written to ``out_dir/index.json``, less its timings): counts,
    skipped junk, one row per image with its mean brightness, and wall-clock seconds.
    """
    from tqdm.auto import tqdm

    lights = list(cfg.illuminations)
    for lv in lights:
        if lv not in cfg.light:
            raise ValueError(f"unknown illumination '{lv}' (have: {', '.join(cfg.light)})")
    if len(set(lights)) != len(lights) or not lights:
        raise ValueError(f"illuminations must be distinct and non-empty, got {lights}")
    records, skipped = read_sdi_annotations(cfg.annotations)
    # natural order of the source images; ids follow it, independent of `limit`
    stems = [_stem(r) for r in records]
    if len(set(stems)) != len(stems):
        raise ValueError(f"{cfg.annotations}: two annotation files name the same image stem")
    indexed = list(enumerate(records))[: None if cfg.limit is None else int(cfg.limit)]
    job_cfg = replace(cfg, illuminations=lights, light={k: cfg.light[k] for k in lights})
    t0 = time.perf_counter()
    rows: list[dict] = []
    with atomic_dir(cfg.out_dir) as tmp:
        (tmp / "img").mkdir()
        (tmp / "json").mkdir()
        jobs = [{"record": r, "index": i, "out": str(tmp), "cfg": job_cfg} for i, r in indexed]
        bar = tqdm(total=len(jobs), desc="dataset2", unit="img", disable=not progress)
        if cfg.workers <= 1:
            for job in jobs:
                rows.extend(_render_one(job))
                bar.update()
        else:
            with cf.ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("spawn")) as pool:
                for res in pool.map(_render_one, jobs, chunksize=2):
                    rows.extend(res)
                    bar.update()
        bar.close()
        wall = time.perf_counter() - t0
        per_class = {"pluckable": sum(r["n_pluckable"] for r in rows if r["illumination"] == lights[0]),
                     "unpluckable": sum(r["n_unpluckable"] for r in rows if r["illumination"] == lights[0])}
        index = {
            "dataset": "dataset2 (semi-synthetic, real StrawDI layouts)",
            "attribution": ATTRIBUTION,
            "source": str(cfg.annotations),
            "seed": int(cfg.seed),
            "illuminations": lights,
            "n_source_images": len(jobs),
            "n_images": len(rows),
            "n_berries_per_light": per_class["pluckable"] + per_class["unpluckable"],
            "per_class_per_light": per_class,
            "skipped": skipped,
            "wall_seconds": wall,
            "workers": int(cfg.workers),
            "render": to_dict(cfg.render),
            "camera": to_dict(cfg.camera),
            "light": {k: to_dict(cfg.light[k]) for k in lights},
            "images": rows,
        }
        # the folder is a DVC output: keep timings (and the worker count, which changes no
        # pixel) out of it, so the same seed gives the same bytes and the same hash
        on_disk = {k: v for k, v in index.items() if k not in ("wall_seconds", "workers")}
        on_disk["images"] = [{k: v for k, v in r.items() if k not in _TIMING_KEYS} for r in rows]
        write_json(tmp / "index.json", on_disk)
    return index


def dataset2_summary(index: dict, *, out_dir: str | os.PathLike, machine) -> tuple[dict, dict, dict]:
    """The stage's benchmark, brightness per light and metrics, from :func:`synthesize_dataset2`'s index.

    Returns ``(bench, mean_brightness {light: mean luma}, metrics)``; ``metrics`` is what
    ``reports/metrics/00_synthesize_dataset2.json`` holds (``machine`` recorded in ``bench``),
    with the domain gap and the occlusion check of :func:`lab.synth.dataset2.realism.realism_summary`.
    """
    import pandas as pd

    rows = pd.DataFrame(index["images"])
    n_src, lights = index["n_source_images"], index["illuminations"]
    wall = float(index["wall_seconds"])
    bench = {
        "machine": machine,
        "workers": index["workers"],
        "wall seconds": wall,
        "wall s / source image (all lights)": wall / n_src,
        "wall s / output image": wall / index["n_images"],
        "CPU s / source image (all lights)": rows["cpu_seconds"].sum() / n_src,
        "CPU s / scene render": rows.loc[rows["seconds"] > 0, "render_s"].mean(),
        "MB on disk": sum(f.stat().st_size for f in Path(out_dir).rglob("*") if f.is_file()) / 1e6,
    }
    brightness = rows.groupby("illumination", sort=False)["mean_brightness"].mean()
    mean_b = {lv: float(brightness.loc[lv]) for lv in lights}
    metrics = {
        "n_source_images": n_src,
        "n_images": index["n_images"],
        "n_berries_per_light": index["n_berries_per_light"],
        "n_pluckable_per_light": index["per_class_per_light"]["pluckable"],
        "n_unpluckable_per_light": index["per_class_per_light"]["unpluckable"],
        "skipped_junk": int(sum(index["skipped"].values())),
        "mean_brightness": mean_b,
        "wall_seconds": wall,
        "seconds_per_source_image": float(bench["wall s / source image (all lights)"]),
        "seconds_per_output_image": float(bench["wall s / output image"]),
        "cpu_seconds_per_source_image": float(bench["CPU s / source image (all lights)"]),
        "workers": index["workers"],
        "disk_mb": float(bench["MB on disk"]),
    }
    pooled, occlusion = realism_summary(index)
    metrics["domain_gap"] = {"reference": REAL_STRAWDI_PHOTOS, **pooled}
    metrics["occlusion"] = occlusion
    return bench, mean_b, metrics
