"""Real StrawDI data as a first-class data set, on a fixture in the real layout the tests write
(``make_strawdi_root``): label-mask truth, the IoU check, clipped boxes, holes, paths that resolve
from any folder, missing folders and images, and DVC tracking the configured real root."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from _datasets_fixtures import REAL_BERRIES, REAL_HOLE, make_strawdi_root
from lab import conversion as cv
from lab import datasets as ds
from lab.__main__ import main as lab_main
from lab.config import project_root
from lab.masks import segmentation_to_mask


def _label(root: Path, split: str, k: int) -> np.ndarray:
    return ds.read_instance_mask(root / split / "label" / f"{k}.png")


def test_splits_found_from_one_root(tmp_path):
    root = make_strawdi_root(tmp_path / "S", per_split={"train": 1, "val": 1, "test": 1}, zipped=("test",))
    found = ds.sdi_root_splits(root)
    assert list(found) == ["train", "val", "test"]
    assert found["test"]["annotations"] == root / "test.zip" and found["val"]["annotations"] == root / "val" / "json"
    assert found["val"]["images"] == root / "val" / "img" and found["val"]["labels"] == root / "val" / "label"
    res = ds.load_sdi_root(root, label_min_iou=0.3)
    assert [r["split"] for r in res.records] == ["train", "val", "test"] and res.junk  # the zip's __MACOSX entry
    with pytest.raises(FileNotFoundError, match="StrawDI_typo"):
        ds.sdi_root_splits(tmp_path / "StrawDI_typo")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no StrawDI split"):
        ds.sdi_root_splits(tmp_path / "empty")


def test_masks_come_from_the_label_pngs_with_holes(tmp_path):
    root = make_strawdi_root(tmp_path / "S", per_split={"val": 1})
    (rec,) = ds.load_sdi_root(root, label_min_iou=0.3).records
    label = _label(root, "val", 1)
    for k, a in enumerate(rec["annotations"]):  # level k + 1 is annotation k
        m = segmentation_to_mask(a["mask_rle"], 60, 80)
        assert np.array_equal(m, label == k + 1) and a["mask_area"] == int((label == k + 1).sum())
    hole = segmentation_to_mask(rec["annotations"][0]["mask_rle"], 60, 80)[REAL_HOLE]
    assert not hole.any() and rec["annotations"][0]["mask_area"] == 18 * 18 - 16
    # JSON polygons 1 px up-left of the label: an 18 px square shifted (1, 1) minus the hole
    assert rec["annotations"][0]["label_iou"] == pytest.approx(273 / 359)
    coco = cv.records_to_coco([rec], margin=1.0, root=root)
    a0, a1, a2 = coco["annotations"]
    assert isinstance(a0["segmentation"], dict) and a0["area"] == 308.0 and a0["label_iou"] < 0.8
    # box: the berry's mask box grown to its key-points (picking point 4 px above) and clipped
    x, y, s = REAL_BERRIES[0]
    assert a0["bbox"] == [x - 1.0, y - 5.0, s + 2.0, s + 6.0]
    assert a1["bbox_raw"][0] == -1.0 and a1["bbox"] == [0.0, 25.0, 13.0, 18.0]
    assert cv.coco_summary(coco)["boxes_clipped"] == 1 and cv.coco_summary(coco)["label_masks"] == 3
    s = cv.label_iou_summary([rec])
    assert s["berries"] == 3 and s["small_berries"] == 3 and s["min_iou"] == pytest.approx(a2["label_iou"])


def test_label_mismatch_is_an_error_naming_the_file_or_skipped(tmp_path):
    root = make_strawdi_root(tmp_path / "S", per_split={"val": 2})
    lab = _label(root, "val", 2)
    swapped = lab.copy()
    swapped[lab == 1], swapped[lab == 3] = 3, 1  # levels in the wrong order: IoU ~ 0
    cv2.imwrite(str(root / "val" / "label" / "2.png"), swapped.astype(np.uint8))
    with pytest.raises(ds.AnnotationError, match=r"val/label/2\.png.*level 1 .*IoU 0\.00"):
        ds.load_sdi_root(root, label_min_iou=0.3)
    res = ds.load_sdi_root(root, label_min_iou=0.3, skip_bad=True)
    assert len(res.records) == 1 and res.skipped[0][0].endswith("val/label/2.png")
    lab[lab == 3] = 0  # a berry missing from the label
    cv2.imwrite(str(root / "val" / "label" / "2.png"), lab.astype(np.uint8))
    with pytest.raises(ds.AnnotationError, match=r"grey levels \[1, 2\] do not match the 3 annotations"):
        ds.load_sdi_root(root, label_min_iou=0.3)


def test_missing_picture_names_every_path_tried(tmp_path):
    root = make_strawdi_root(tmp_path / "S", per_split={"val": 2}, zipped=())
    (root / "val" / "img" / "2.png").unlink()
    with pytest.raises(ds.AnnotationError) as err:
        ds.load_sdi_root(root, label_min_iou=0.3)
    for p in (root / "val" / "img" / "2.png", root / "img" / "2.png", root / "2.png"):
        assert str(p) in str(err.value)


def test_cli_paths_resolve_from_any_folder(tmp_path, monkeypatch, capsys):
    root = make_strawdi_root(tmp_path / "data" / "StrawDI_Db1", per_split={"val": 1, "test": 1})
    monkeypatch.chdir(tmp_path / "data")
    assert lab_main(["convert", "--format", "sdi", "--root", "StrawDI_Db1", "--out", "out/sdi.json"]) == 0
    text = capsys.readouterr().out
    assert "splits: test, val" in text and "label masks used: 6 of 6" in text
    coco = json.loads((tmp_path / "data" / "out" / "sdi.json").read_text())
    assert coco["info"]["image_root"] == "../StrawDI_Db1" and coco["info"]["splits"] == ["test", "val"]
    assert {i["split"] for i in coco["images"]} == {"val", "test"} and coco["images"][0]["file_name"] == "val/img/1.png"
    monkeypatch.chdir(tmp_path)  # elsewhere: the file still resolves
    image_root = ds.coco_image_root("data/out/sdi.json")
    assert all(ds.resolve_image(i, image_root=image_root).is_file() for i in coco["images"])
    assert all(min(a["bbox"][:2]) >= 0 for a in coco["annotations"])
    assert lab_main(["convert", "--format", "sdi", "--root", str(root), "--out", "abs.json", "--absolute"]) == 0
    coco = json.loads((tmp_path / "abs.json").read_text())
    assert all(Path(i["file_name"]).is_absolute() and Path(i["file_name"]).is_file() for i in coco["images"])


def test_cli_images_missing_is_a_counted_warning_or_an_error(tmp_path, capsys):
    root = make_strawdi_root(tmp_path / "S", per_split={"test": 2}, pictures=False)
    assert lab_main(["convert", "--format", "sdi", "--annotations", str(root / "test.zip"),
                     "--out", str(tmp_path / "a.json")]) == 0
    assert "warning: 2 of 2 images not found" in capsys.readouterr().out
    out = tmp_path / "b.json"
    assert lab_main(["convert", "--format", "sdi", "--annotations", str(root / "test.zip"),
                     "--images", str(tmp_path / "pics_typo"), "--out", str(out)]) == 1
    assert "pics_typo" in capsys.readouterr().err and not out.exists()


def test_stage_records_label_iou_and_counts_per_split(tmp_path):
    root = make_strawdi_root(tmp_path / "S", per_split={"val": 2, "test": 1})
    res = cv.convert_sources({"sdi": {"format": "sdi-root", "root": str(root)}}, out_dir=tmp_path / "coco",
                             fractions={"train": 1}, seed=0, margin=1.0, skip_bad=False, label_min_iou=0.3)
    m = cv.stage_metrics(res, margin=1.0, machine="m")["sdi"]
    assert (m["images_val"], m["images_test"], m["images_train"]) == (2, 1, 0)
    assert m["label_masks_val"] == 6 and m["label_iou_val"]["berries"] == 6 and m["images_available_val"]
    assert m["label_iou_test"]["mean_iou"] == pytest.approx(m["label_iou_val"]["mean_iou"])
    t = cv.label_iou_table(res)
    assert list(t.index) == [("sdi", "val"), ("sdi", "test")]
    assert not cv.output_problems(tmp_path / "coco", "sdi")
    val = json.loads((tmp_path / "coco" / "sdi" / "val.json").read_text())
    # the stage's image root is the project root; a real root outside it is written absolute
    assert ds.coco_image_root(tmp_path / "coco" / "sdi" / "val.json") == project_root()
    assert val["images"][0]["file_name"] == str(root / "val" / "img" / "1.png")


@pytest.mark.skipif(shutil.which("dvc", path=str(Path(sys.executable).parent)) is None, reason="dvc not installed")
def test_dvc_tracks_the_configured_real_root(tmp_path):
    """dvc.yaml's convert deps that come from params.yaml, in a scratch DVC project: editing a real
    annotation makes the stage stale (the deps of the real dvc.yaml, templated the same way)."""
    dvc = str(Path(sys.executable).parent / "dvc")
    stage = yaml.safe_load((project_root() / "dvc.yaml").read_text())["stages"]["convert"]
    templated = [d for d in stage["deps"] if d.startswith("${convert.")]
    assert "${convert.sdi_root}" in templated
    root = make_strawdi_root(tmp_path / "StrawDI_Db1", per_split={"val": 1}, zipped=())
    other = tmp_path / "other"
    other.mkdir()
    params = {"convert": {k[len("${convert."):-1]: str(other) for k in templated}}
    params["convert"]["sdi_root"] = str(root)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump(
        {"stages": {"convert": {"cmd": "echo done > out.txt", "deps": templated, "outs": ["out.txt"]}}}))
    env = dict(os.environ, DVC_NO_ANALYTICS="1")
    run = lambda *a: subprocess.run([dvc, *a], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert run("init", "--no-scm").returncode == 0
    r = run("repro")
    assert r.returncode == 0, r.stderr
    assert "up to date" in run("status").stdout.lower()
    (root / "val" / "json" / "1.json").unlink()  # a real annotation deleted
    out = run("status").stdout
    assert "changed deps" in out and "StrawDI_Db1" in out


@pytest.mark.slow
def test_conversion_notebook_with_a_real_root(tmp_path):
    """The stage with a real StrawDI root set (about 20 s): val and test with label-mask truth, the
    polygon-vs-label IoU in the metrics and the report, every split registered."""
    from _datasets_fixtures import make_dataset2, make_dyson
    from lab.pipeline import run_notebook

    root = make_strawdi_root(tmp_path / "StrawDI_Db1", per_split={"val": 2, "test": 1})
    html = run_notebook(project_root() / "notebooks" / "02_dataset_conversion.ipynb", tmp_path / "02.html",
                        section="convert", progress=False,
                        parameters={"dataset1_root": str(make_dyson(tmp_path / "d1", n=2)),
                                    "dataset2_root": str(make_dataset2(tmp_path / "d2", n=2)),
                                    "sdi_root": str(root), "out_dir": str(tmp_path / "coco"),
                                    "metrics": str(tmp_path / "m.json")})
    m = json.loads((tmp_path / "m.json").read_text())["sdi"]
    assert (m["images_val"], m["images_test"], m["missing_images"]) == (2, 1, 0)
    assert m["label_masks_val"] == 6 and m["label_iou_val"]["mean_iou"] == pytest.approx(m["label_iou_test"]["mean_iou"])
    assert "Label masks against the JSON polygons" in html.read_text() and "mean_iou_small" in html.read_text()
    val = json.loads((tmp_path / "coco" / "sdi" / "val.json").read_text())
    assert all(isinstance(a["segmentation"], dict) for a in val["annotations"])


def _disagreeing_root(tmp_path: Path) -> Path:
    """A real-layout root whose ``val/label/2.png`` has level 2 moved 8 px down: it overlaps
    annotation 1's polygon with IoU ~0.14 (< 0.3), as 4 of the published val/test pictures do."""
    root = make_strawdi_root(tmp_path / "S", per_split={"val": 2}, zipped=())
    lab = _label(root, "val", 2)
    x, y, s = REAL_BERRIES[1]
    lab[lab == 2] = 0
    lab[y + 8:y + 8 + s, x:x + s] = 2
    cv2.imwrite(str(root / "val" / "label" / "2.png"), lab.astype(np.uint8))
    return root


def test_disagreeing_label_falls_back_to_the_polygon_or_is_dropped(tmp_path):
    root = _disagreeing_root(tmp_path)
    with pytest.raises(ds.AnnotationError, match=r"val/label/2\.png: level 2 overlaps annotation 1's polygon .*"
                                                 r"label_disagreement"):
        ds.load_sdi_root(root, label_min_iou=0.3)  # the library's default: an error, as before
    res = ds.load_sdi_root(root, label_min_iou=0.3, label_disagreement="polygon")
    good, bad = res.records
    assert not res.skipped and len(bad["annotations"]) == 3
    (d,) = res.label_disagreements
    assert d["file"].endswith("val/label/2.png") and (d["level"], d["annotation"], d["action"]) == (2, 1, "polygon")
    assert 0.05 < d["iou"] < 0.3
    fallback = bad["annotations"][1]
    assert "mask_rle" not in fallback and fallback["label_fallback"] == "polygon"
    assert all("mask_rle" in a for i, a in enumerate(bad["annotations"]) if i != 1)
    assert all("mask_rle" in a for a in good["annotations"])
    coco = cv.records_to_coco([bad], margin=1.0, root=root)
    a1 = coco["annotations"][1]
    assert isinstance(a1["segmentation"], list) and a1["label_fallback"] == "polygon"
    assert a1["area"] == cv.polygon_area(a1["segmentation"], height=60, width=80) and cv.coco_summary(coco)["label_masks"] == 2
    dropped = ds.load_sdi_root(root, label_min_iou=0.3, label_disagreement="drop")
    assert [len(r["annotations"]) for r in dropped.records] == [3, 2]
    assert dropped.label_disagreements[0]["action"] == "drop" and dropped.records[1]["annotations"][1]["bbox"][0] == 49
    with pytest.raises(ValueError, match="on_disagreement must be one of polygon, drop, error"):
        ds.load_sdi_root(root, label_min_iou=0.3, label_disagreement="keep")


def test_stage_counts_and_lists_the_disagreeing_labels(tmp_path, capsys):
    root = _disagreeing_root(tmp_path)
    with pytest.warns(cv.LabelDisagreementWarning, match=r"sdi: 1 berries .*kept as the polygon.*val/label/2\.png:2"):
        res = cv.convert_sources({"sdi": {"format": "sdi-root", "root": str(root)}}, out_dir=tmp_path / "coco",
                                 fractions={"train": 1}, seed=0, margin=1.0, skip_bad=False, label_min_iou=0.3,
                                 label_disagreement="polygon", root=root)
    meta = res["sdi"]["meta"]
    assert meta["label_disagreements"]["count"] == 1 and meta["label_disagreements"]["action"] == "polygon"
    assert meta["label_disagreements"]["berries"][0]["berry"] == "val/label/2.png:2" and meta["label_masks"]["val"] == 5
    m = cv.stage_metrics(res, margin=1.0, machine="m")["sdi"]
    assert (m["label_disagreements"], m["label_disagreement_berries"], m["berries_val"]) == (1, ["val/label/2.png:2"], 6)
    table = cv.label_disagreement_table({"sdi": meta})
    assert table.to_dict("records") == [{"dataset": "sdi", "berry": "val/label/2.png:2",
                                         "iou": meta["label_disagreements"]["berries"][0]["iou"], "action": "polygon"}]
    assert not cv.output_problems(tmp_path / "coco", "sdi")
    val = json.loads((tmp_path / "coco" / "sdi" / "val.json").read_text())
    assert sum(isinstance(a["segmentation"], list) for a in val["annotations"]) == 1
    assert lab_main(["convert", "--format", "sdi", "--root", str(root), "--out", str(tmp_path / "c.json"),
                     "--label-disagreement", "drop"]) == 0
    out = capsys.readouterr().out
    assert "warning: 1 berries whose label level disagrees with its JSON polygon (IoU < 0.3): dropped" in out
    assert "berries: 5" in out and "val/label/2.png:2: IoU 0.1" in out


def test_a_root_as_downloaded_img_and_label_only(tmp_path, capsys):
    """StrawDI_Db1 as users have it (``<split>/img`` + ``<split>/label``, 1008 x 756, no JSONs): masks and
    boxes from the label levels, no key-points (num_keypoints 0), no class invented (category 3)."""
    from lab import schema
    from lab.datasets import sdi

    root = make_strawdi_root(tmp_path / "S", per_split={"val": 2}, zipped=(), w=1008, h=756)
    shutil.rmtree(root / "val" / "json")
    assert ds.sdi_root_splits(root)["val"]["annotations"] is None
    res = ds.load_sdi_root(root, label_min_iou=0.3)
    rec = res.records[0]
    assert [r["split"] for r in res.records] == ["val", "val"] and rec["label_only"]
    a0 = rec["annotations"][0]
    x, y, s = REAL_BERRIES[0]
    assert a0["mask_bbox"] == [x, y, x + s, y + s] and a0["mask_area"] == s * s - 16  # the hole kept
    assert a0["category_id"] == len(schema.CLASSES) and a0["class_unknown"] and set(a0["keypoints"]) == {0.0}
    out = tmp_path / "coco"
    cv.convert_sources({"sdi": {"format": "sdi-root", "root": str(root)}}, out_dir=out, fractions={"train": 1},
                       seed=0, margin=1.0, skip_bad=False, label_min_iou=0.3, root=root)
    val = json.loads((out / "sdi" / "val.json").read_text())
    assert [c["id"] for c in val["categories"]] == [1, 2, 3] and val["categories"][2]["name"] == schema.UNKNOWN_CLASS
    assert {a["category_id"] for a in val["annotations"]} == {3} and {a["num_keypoints"] for a in val["annotations"]} == {0}
    assert val["annotations"][1]["bbox"] == [0.0, 30.0, 12.0, 12.0]  # the label's box: no JSON box from -1
    meta = json.loads((out / "sdi" / "meta.json").read_text())
    assert meta["label_only_splits"]["val"] and meta["splits"]["val"]["class_unknown"] == 6
    assert meta["splits"]["val"]["per_class"] == {"pluckable": 0, "unpluckable": 0}
    assert not cv.output_problems(out, "sdi")
    assert cv.source_table({"sdi": {"root": str(root)}}, {"sdi": meta}).loc["sdi", "berries of no class"] == 6
    assert lab_main(["convert", "--format", "sdi", "--root", str(root), "--out", str(tmp_path / "c.json")]) == 0
    assert "no class (label PNGs without key-point JSONs" in capsys.readouterr().out
    # a split with pictures but neither JSONs nor label PNGs: an error naming both and where P1 publishes the JSONs
    shutil.rmtree(root / "val" / "label")
    with pytest.raises(FileNotFoundError, match=r"val: neither key-point JSONs .*val/json.*val\.zip.*val/label.*"
                                                r"imanlab/strawberry-pp-w-r-dataset"):
        ds.sdi_root_splits(root)
    assert "imanlab" in sdi.SDI_KEYPOINTS_SOURCE
