"""The Dataset-2 notebook's remaining work: the source and per-light tables, the example
pictures it shows, the pixel-luma histograms and the stage's closing checks."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ...datasets import SDI_TEST_COUNTS
from ...draw import draw_instances, record_instances
from ...io import read_rgb
from ...schema import CLASSES, KEYPOINT_NAMES
from .config import Synth2Config

__all__ = ["source_table", "source_visibility", "per_light_table", "Examples", "pick_examples", "load_picture",
           "annotated_picture", "closeups", "occluded_keypoints", "luma_histograms", "check_dataset2"]


def source_table(records: list[dict], skipped: dict) -> pd.DataFrame:
    """One row: source pictures, berries, berries per class, the most berries in one picture
    and each kind of file skipped. records, skipped : :func:`read_sdi_annotations`."""
    cats = [a["category_id"] for r in records for a in r["annotations"]]
    return pd.DataFrame({
        "images": [len(records)], "berries": [len(cats)],
        CLASSES[0]: [cats.count(0)], CLASSES[1]: [cats.count(1)],
        "max berries / image": [max(len(r["annotations"]) for r in records)],
        **{f"skipped {k}": [v] for k, v in skipped.items()},
    })


def source_visibility(records: list[dict]) -> pd.DataFrame:
    """Key-points per visibility flag (v = 0, 1, 2), one row per key-point name."""
    vis = np.array([a["keypoints"][2::3] for r in records for a in r["annotations"]])
    return pd.DataFrame({v: (vis == v).sum(0) for v in (0, 1, 2)}, index=list(KEYPOINT_NAMES)).rename(
        columns={0: "not annotated (v=0)", 1: "occluded (v=1)", 2: "visible (v=2)"})


def per_light_table(rows: pd.DataFrame) -> pd.DataFrame:
    """Pictures, berries (per class) and mean luma (mean, sd) per illumination, in the
    order the lights appear. rows : the index's ``images`` as a DataFrame."""
    return rows.groupby("illumination", sort=False).agg(
        images=("file_name", "size"), berries=("n_berries", "sum"),
        pluckable=("n_pluckable", "sum"), unpluckable=("n_unpluckable", "sum"),
        mean_brightness=("mean_brightness", "mean"), std_brightness=("mean_brightness", "std"))


@dataclass
class Examples:
    """The source pictures the report shows (:func:`pick_examples`)."""

    by_stem: dict       #: stem -> source record
    stems: list         #: the synthesized stems, in order
    counts: dict        #: stem -> berries
    has_ripe: list      #: stems with a pluckable berry
    examples: list      #: up to 3: the most crowded picture, two with a pluckable berry, the first
    closeup: str        #: the stem of the close-up: the first with a pluckable berry (else the first)


def pick_examples(records: list[dict], rows: pd.DataFrame) -> Examples:
    """The pictures to show: the most crowded one, the first two holding a pluckable berry and
    the first one, without repeats, at most 3; the close-up's picture."""
    by_stem = {Path(r["file_name"]).stem: r for r in records}
    stems = list(dict.fromkeys(rows["stem"]))
    counts = {s: len(by_stem[s]["annotations"]) for s in stems}
    has_ripe = [s for s in stems if any(a["category_id"] == 0 for a in by_stem[s]["annotations"])]
    examples = list(dict.fromkeys([max(stems, key=counts.get)] + has_ripe[:2] + stems[:1]))[:3]
    return Examples(by_stem, stems, counts, has_ripe, examples, has_ripe[0] if has_ripe else stems[0])


def load_picture(out_dir: str | os.PathLike, stem: str, light: str) -> np.ndarray:
    """RGB of the synthesized ``img/<stem>_<light>.png``."""
    return read_rgb(Path(out_dir) / f"img/{stem}_{light}.png")


def annotated_picture(out_dir: str | os.PathLike, record: dict, light: str) -> np.ndarray:
    """The picture of ``record`` under ``light`` with its annotations drawn (:mod:`lab.draw`)."""
    return draw_instances(load_picture(out_dir, Path(record["file_name"]).stem, light),
                          record_instances(record["annotations"]))


def closeups(picture: np.ndarray, record: dict, pad: int = 25) -> dict:
    """``{class id: crop or None}``: the largest box of each class (0 pluckable, 1 unpluckable)
    of ``record`` cut from ``picture`` with ``pad`` pixels around (clipped at the top-left)."""
    out = {}
    for cat in (0, 1):
        anns = [a for a in record["annotations"] if a["category_id"] == cat]
        if not anns:
            out[cat] = None
            continue
        a = max(anns, key=lambda a: (a["bbox"][2] - a["bbox"][0]) * (a["bbox"][3] - a["bbox"][1]))
        x0, y0, x1, y1 = (int(v) for v in a["bbox"])
        out[cat] = picture[max(0, y0 - pad): y1 + pad, max(0, x0 - pad): x1 + pad]
    return out


def occluded_keypoints(record: dict) -> np.ndarray:
    """(N, 2) x, y of the key-points of ``record`` marked occluded (v = 1)."""
    k = np.array([a["keypoints"] for a in record["annotations"]], dtype=float).reshape(-1, 3)
    return k[k[:, 2] == 1, :2]


def luma_histograms(out_dir: str | os.PathLike, stems, lights) -> dict:
    """``{light: (256,) fraction of pixels at each luma}`` over the pictures of ``stems``."""
    import cv2

    out = {}
    for lv in lights:
        h = np.zeros(256)
        for stem in stems:
            luma = cv2.cvtColor(load_picture(out_dir, stem, lv), cv2.COLOR_RGB2GRAY)
            h += np.bincount(luma.ravel(), minlength=256)
        out[lv] = h / h.sum()
    return out


def check_dataset2(cfg: Synth2Config, index: dict, by_stem: dict, *, occlusion: dict, mean_brightness: dict) -> None:
    """The stage's closing checks; AssertionError saying which otherwise.

    One picture per source picture and light, as many JSON files; about 25 of them read back:
    the picture exists with its size, its light is configured, its annotations are its
    source's; no timings in ``index.json``; no occluded key-point drawn visible; each light's
    mean luma within its jitter (+ 0.02) of its target; all of the published test zip (no
    ``limit``): its counts (:data:`lab.datasets.SDI_TEST_COUNTS`).

    index : :func:`synthesize_dataset2`; by_stem : source records by stem;
    occlusion, mean_brightness : of :func:`realism_summary` / :func:`dataset2_summary`.
    """
    import cv2

    out, lights = Path(cfg.out_dir), index["illuminations"]
    n_src = index["n_source_images"]
    if index["n_images"] != n_src * len(lights):
        raise AssertionError(f"{index['n_images']} pictures, not {n_src} x {len(lights)} lights")
    n_png, n_json = len(list((out / "img").glob("*.png"))), len(list((out / "json").glob("*.json")))
    if not n_png == index["n_images"] == n_json:
        raise AssertionError(f"{n_png} PNGs and {n_json} JSON files for {index['n_images']} pictures")
    for jf in sorted((out / "json").glob("*.json"))[:: max(1, index["n_images"] // 25)]:
        d = json.loads(jf.read_text())
        if not ((out / d["file_name"]).is_file() and d["illumination"] in lights):
            raise AssertionError(f"{jf}: picture {d['file_name']} missing or light {d['illumination']!r} unknown")
        if d["annotations"] != by_stem[Path(d["source_file_name"]).stem]["annotations"]:
            raise AssertionError(f"{jf}: annotations differ from the source's")
        if cv2.imread(str(out / d["file_name"])).shape != (d["height"], d["width"], 3):
            raise AssertionError(f"{jf}: picture size differs from the JSON's")
    on_disk = json.loads((out / "index.json").read_text())
    if "wall_seconds" in on_disk or {"render_s", "seconds", "cpu_seconds"} & set(on_disk["images"][0]):
        raise AssertionError(f"{out / 'index.json'} holds timings")
    if not (occlusion["occluded_keypoints_drawn_visible"] == 0 and occlusion["min_occluder_cover"] == 1.0):
        raise AssertionError(f"occlusion check: {occlusion}")
    # the exposure hit each light's mean luma (low < normal < high in params.yaml), within its jitter
    for lv in lights:
        if not abs(mean_brightness[lv] / cfg.light[lv].target_luma - 1) <= cfg.light[lv].jitter + 0.02:
            raise AssertionError(f"{lv}: mean luma {mean_brightness[lv]:.1f}, target {cfg.light[lv].target_luma}")
    if cfg.limit is None and Path(cfg.annotations).name == "test.zip":  # all of the published file
        expected = SDI_TEST_COUNTS
        if (n_src, index["n_berries_per_light"]) != (expected["images"], expected["berries"]):
            raise AssertionError(f"{n_src} pictures, {index['n_berries_per_light']} berries: not the published test split")
        if index["per_class_per_light"] != {k: expected[k] for k in CLASSES}:
            raise AssertionError(f"per class {index['per_class_per_light']}: not the published test split")
