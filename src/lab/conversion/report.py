"""The conversion notebook's remaining work: its source and metrics tables, reading back what
was written, the examples it draws and the stage's closing checks."""

from __future__ import annotations

import os
from pathlib import Path

from .. import schema
from ..datasets import SDI_TEST_COUNTS, SPLITS, coco_image_root, is_published_test_zip
from ..io import read_json
from .coco import output_problems
from .tables import containment, visibility_table

__all__ = ["source_table", "read_outputs", "visibility_by_dataset", "containment_table", "example_images",
           "metrics_table", "check_conversion"]

#: the columns of :func:`containment_table`, as the report names them
CONTAINMENT_COLUMNS = {"before": "before growing", "after": "after growing",
                       "after_d2": "after, as Detectron-2 reads", "raw_d2": "before, as Detectron-2 reads"}


def source_table(sources: dict, metas: dict):
    """pandas DataFrame, one row per data set: its root, images available and missing, label
    masks, berries of no class (a split of label PNGs without key-point JSONs: their mask and box
    are truth, their class is not known and is not guessed), whether splits came from folders,
    archive junk and bad files skipped.

    sources : :func:`lab.conversion.sources_from_config`; metas : each data set's ``meta``.
    """
    import pandas as pd

    return pd.DataFrame({name: {"root": s["root"], "images available": metas[name]["images_available"],
                                "images missing": metas[name]["missing_images"],
                                "label masks": sum(metas[name]["label_masks"].values()),
                                # label PNGs without key-point JSONs: masks and boxes, no class invented
                                "berries of no class": metas[name]["total"].get("class_unknown", 0),
                                "splits from folders": metas[name]["split_from_folders"],
                                "archive junk skipped": metas[name]["junk_skipped"],
                                "bad files skipped": len(metas[name]["bad_skipped"])}
                         for name, s in sources.items()}).T


def read_outputs(out_dir: str | os.PathLike, names) -> dict:
    """``{name: {split: COCO dict}}``: the split files :func:`lab.conversion.convert_dataset` wrote."""
    return {name: {s: read_json(Path(out_dir) / name / f"{s}.json") for s in SPLITS} for name in names}


def visibility_by_dataset(cocos: dict):
    """pandas DataFrame: :func:`lab.conversion.visibility_table` of every annotation of each data
    set (all splits together), indexed by (data set, key-point)."""
    import pandas as pd

    return pd.concat({name: visibility_table([a for c in cs.values() for a in c["annotations"]])
                      for name, cs in cocos.items()})


def containment_table(results: dict, *, margin: float):
    """pandas DataFrame: :func:`lab.conversion.containment` per data set, columns named as in
    the report (:data:`CONTAINMENT_COLUMNS`). results : :func:`convert_sources`' return value."""
    import pandas as pd

    return pd.DataFrame({name: containment(r["loaded"].records, margin=margin)
                         for name, r in results.items()}).T.rename(columns=CONTAINMENT_COLUMNS)


def example_images(out_dir: str | os.PathLike, name: str, splits: dict, n: int) -> tuple[dict, list, Path]:
    """``(coco, image ids, image root)`` to draw for data set ``name``: the first split of
    train / val / test holding images, and in it the first image of each of its first ``n``
    picture groups (one example per picture, not the same picture in three lights).

    splits : ``{split: COCO dict}``, one entry of :func:`read_outputs`.
    """
    coco = next(c for c in (splits["train"], splits["val"], splits["test"]) if c["images"])
    by_group: dict = {}
    for i in coco["images"]:
        by_group.setdefault(i.get("group", i["id"]), i["id"])
    return coco, list(by_group.values())[:n], coco_image_root(Path(out_dir) / name / "meta.json", coco)


def metrics_table(out: dict):
    """pandas DataFrame: images, berries and conversion time per data set of :func:`stage_metrics`' dict."""
    import pandas as pd

    return pd.DataFrame({name: {k: m[k] for k in ("images", "berries", "seconds", "seconds_per_1000_berries")}
                         for name, m in out.items() if name != "machine"}).T


def check_conversion(metas: dict, out_dir: str | os.PathLike, *, sdi_splits: dict, skip_bad: bool) -> None:
    """The stage's closing checks; AssertionError naming the data set (or the problems) otherwise.

    Every data set has images and berries, every key-point inside its box (also as
    Detectron-2 reads it), split counts adding up to the total, the schema's key-point names
    and OKS sigmas, no visible key-point outside, its images available or counted missing,
    and nothing wrong on disk (:func:`output_problems`). When the configured SDI test split is
    the published zip and nothing was skipped, its counts are the published ones
    (:data:`lab.datasets.SDI_TEST_COUNTS`).

    sdi_splits : :func:`lab.datasets.sdi_root_splits` of the configured SDI root.
    """
    for name, meta in metas.items():
        t = meta["total"]
        if not (t["images"] > 0 and t["berries"] > 0):
            raise AssertionError(name)
        if not (t["keypoints_inside"] == 1.0 and t["keypoints_inside_d2"] == 1.0):
            raise AssertionError(name)
        if sum(meta["splits"][s]["images"] for s in SPLITS) != t["images"]:
            raise AssertionError(name)
        if meta["keypoint_names"] != list(schema.KEYPOINT_NAMES) or meta["oks_sigmas"] != list(schema.OKS_SIGMAS):
            raise AssertionError
        if not (t["visible_outside"] == 0 and (meta["images_available"] or meta["missing_images"] > 0)):
            raise AssertionError(name)
        problems = output_problems(out_dir, name)
        if problems:
            raise AssertionError(problems[:5])
    if "test" in sdi_splits and is_published_test_zip(sdi_splits["test"]["annotations"]) and not skip_bad:
        t, expected = metas["sdi"]["splits"]["test"], SDI_TEST_COUNTS  # all of the published file
        if (t["images"], t["berries"]) != (expected["images"], expected["berries"]):
            raise AssertionError
        if t["per_class"] != {k: expected[k] for k in schema.CLASSES}:
            raise AssertionError
