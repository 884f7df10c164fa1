"""COCO conversion: box growing, areas, splits, the written files and the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _datasets_fixtures import berry, make_dataset2, make_dyson, make_strawdi
from lab import conversion as cv
from lab import datasets as ds
from lab import draw, schema
from lab.__main__ import main as lab_main
from lab.config import load_params, project_root
from lab.params import ConfigError, load_config

SDI_ZIP = project_root() / "data" / "raw" / "sdi_keypoints" / "test.zip"
FRACTIONS = {"train": 0.6, "val": 0.2, "test": 0.2}


def test_grow_box_encloses_keypoints_with_margin():
    kp = [25, 15, 2, 12, 5, 1, 0, 0, 0, 99, 99, 0, 15, 15, 2]  # v = 0 points are ignored
    assert cv.grow_box([10, 10, 20, 20], kp, margin=0) == [10.0, 5.0, 25.0, 20.0]
    assert cv.grow_box([10, 10, 20, 20], kp, margin=1) == [10.0, 4.0, 26.0, 20.0]
    # clipped to the image, never shrunk
    assert cv.grow_box([10, 10, 20, 20], [29.5, 1, 2] + [0] * 12, margin=1, width=30, height=30) == [10, 0, 30, 20]
    assert cv.grow_box([10, 10, 20, 20], [0] * 15, margin=1) == [10, 10, 20, 20]


def test_box_holds_keypoints():
    kp = [10, 5, 2, 3, 3, 1] + [0] * 9
    assert cv.box_holds_keypoints([0, 0, 10, 10], kp)
    assert not cv.box_holds_keypoints([0, 0, 10, 10], kp, shift=0.5)
    assert not cv.box_holds_keypoints([4, 0, 10, 10], kp)
    assert cv.box_holds_keypoints([4, 0, 10, 10], kp, visible_only=True)


def test_polygon_area_exact():
    assert cv.polygon_area([[0, 0, 10, 0, 10, 10, 0, 10]], height=20, width=20) == 100.0
    # two pieces of one occluded berry: the union
    two = [[0, 0, 4, 0, 4, 5, 0, 5], [10, 10, 13, 10, 13, 12, 10, 12]]
    assert cv.polygon_area(two, height=20, width=20) == 26.0


def test_assign_splits_seeded_grouped_and_folder():
    recs = [{"group": f"{i}", "split": None} for i in range(20) for _ in range(3)]
    a = cv.assign_splits(recs, fractions=FRACTIONS, seed=1)
    assert a == cv.assign_splits(recs, fractions=FRACTIONS, seed=1)
    assert a != cv.assign_splits(recs, fractions=FRACTIONS, seed=2)
    assert [a.count(s) // 3 for s in ds.SPLITS] == [12, 4, 4]
    for i in range(0, 60, 3):  # the three lights of a picture share a split
        assert len(set(a[i:i + 3])) == 1
    assert cv.assign_splits([{"split": "val"}, {"split": "test"}], fractions=FRACTIONS, seed=0) == ["val", "test"]
    tiny = cv.assign_splits([{"group": str(i)} for i in range(3)], fractions={"train": 0.9, "val": 0.05, "test": 0.05},
                            seed=0)
    assert sorted(tiny) == ["test", "train", "val"]
    with pytest.raises(ValueError, match="fractions"):
        cv.assign_splits(recs, fractions={"train": 0}, seed=0)


def test_records_to_coco(tmp_path):
    rec = {"file_name": str(tmp_path / "img" / "a.png"), "image_id": 7, "height": 40, "width": 50,
           "annotations": [berry(10, 10, 12, cat=0), dict(berry(30, 20, 10, cat=1), weight_g=9.0)]}
    coco = cv.records_to_coco([rec], root=tmp_path, margin=1.0)
    assert coco["categories"] == schema.coco_categories()
    (img,) = coco["images"]
    assert img["file_name"] == "img/a.png" and img["source_image_id"] == 7
    a0, a1 = coco["annotations"]
    assert [a0["category_id"], a1["category_id"]] == [1, 2]
    assert a0["area"] == 144.0 and a0["num_keypoints"] == 5 and a0["iscrowd"] == 0
    # picking point 4 px above the square: box grown to y = 10 - 4 - 1; grasps on the sides +- 1
    assert a0["bbox"] == [9.0, 5.0, 14.0, 18.0] and a0["bbox_raw"] == [10, 10, 22, 22]
    assert a1["weight_g"] == 9.0 and a1["segmentation"] == rec["annotations"][1]["segmentation"]
    s = cv.coco_summary(coco)
    assert s["per_class"] == {"pluckable": 1, "unpluckable": 1}
    assert s["raw_keypoints_inside"] == 0.0 and s["keypoints_inside"] == s["keypoints_inside_d2"] == 1.0


def test_convert_dataset_writes_splits_and_meta(tmp_path):
    root = make_dataset2(tmp_path / "d2", n=5)
    meta = cv.convert_dataset("d2", ds.load_sdi(root), out_dir=tmp_path / "coco", fractions=FRACTIONS, seed=3,
                              root=tmp_path, margin=1.0)
    out = tmp_path / "coco" / "d2"
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "test.json", "train.json", "val.json"]
    on_disk = json.loads((out / "meta.json").read_text())
    assert on_disk["keypoint_names"] == list(schema.KEYPOINT_NAMES)
    assert on_disk["keypoint_flip_map"] == [["left_grasp", "right_grasp"]]
    assert on_disk["oks_sigmas"] == list(schema.OKS_SIGMAS) and on_disk["skeleton"] == [[1, 2], [2, 3], [4, 5]]
    assert on_disk["images_available"] and meta["total"]["images"] == 15 and meta["total"]["berries"] == 30
    ids, ann_ids, groups = [], [], {}
    for split in ds.SPLITS:
        coco = json.loads((out / f"{split}.json").read_text())
        ids += [i["id"] for i in coco["images"]]
        ann_ids += [a["id"] for a in coco["annotations"]]
        for i in coco["images"]:
            assert (tmp_path / i["file_name"]).exists()
            groups.setdefault(i["group"], set()).add(split)
    assert len(set(ids)) == len(ids) == 15 and len(set(ann_ids)) == 30
    assert all(len(s) == 1 for s in groups.values())


def test_convert_dataset_strawdi_folders_and_atomic(tmp_path, monkeypatch):
    images, anns = make_strawdi(tmp_path / "sdi", tmp_path / "ann", per_split={"train": 2, "val": 1, "test": 1})
    meta = cv.convert_dataset("s", ds.load_sdi(anns, images=images), out_dir=tmp_path / "coco",
                              fractions=FRACTIONS, seed=0, root=tmp_path, margin=1.0)
    assert meta["split_from_folders"] and [meta["splits"][s]["images"] for s in ds.SPLITS] == [2, 1, 1]
    before = (tmp_path / "coco" / "s" / "train.json").read_text()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(cv.coco, "write_json", boom)
    with pytest.raises(RuntimeError):
        cv.convert_dataset("s", ds.load_sdi(anns), out_dir=tmp_path / "coco", fractions=FRACTIONS, seed=0, margin=1.0)
    assert (tmp_path / "coco" / "s" / "train.json").read_text() == before
    assert sorted(p.name for p in (tmp_path / "coco").iterdir()) == ["s"]


def test_tables(tmp_path):
    res = ds.load_dyson(make_dyson(tmp_path / "d1", n=2))
    vis = cv.visibility_table(res.records)
    assert list(vis.index) == list(schema.KEYPOINT_NAMES)
    assert vis.loc["left_grasp", "v1 occluded"] == 4 and vis.loc["top", "v2 visible"] == 4
    c = cv.containment(res.records, margin=1.0)
    assert c["boxes"] == 4 and c["before"] == 0.0 and c["after"] == c["after_d2"] == 1.0
    meta = cv.convert_dataset("d1", res, out_dir=tmp_path / "coco", fractions=FRACTIONS, seed=0, root=tmp_path,
                              margin=1.0)
    t = cv.count_table({"d1": meta})
    assert t.loc[("d1", "total"), "pluckable"] == 2 and t.loc[("d1", "total"), "images"] == 2


def test_draw_example(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = ds.load_dyson(make_dyson(tmp_path / "d1", n=1))
    coco = cv.records_to_coco(res.records, root=tmp_path, margin=1.0)
    fig, ax = plt.subplots()
    cv.draw_example(ax, coco, 1, root=tmp_path)
    assert len(ax.images) == 1
    shown = ax.images[0].get_array()
    assert shown.shape == (48, 64, 3)
    # the (grown) box of the first berry drawn in the pluckable colour: its bottom edge, left end
    x, y, w, h = (int(round(v)) for v in coco["annotations"][0]["bbox"])
    assert list(shown[y + h, x + 1]) == list(draw.CLASS_COLOURS[0])
    cv.draw_example(ax, dict(coco, images=[dict(coco["images"][0], file_name="missing.png")]), 1, root=tmp_path)
    plt.close(fig)


# ----------------------------------------------------------------------------- CLI

def test_cli_real_annotations_done_when(tmp_path, capsys):
    out = tmp_path / "x.json"
    assert lab_main(["convert", "--format", "sdi", "--annotations", str(SDI_ZIP), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "images: 200" in text and "berries: 1132" in text
    assert "pluckable: 152" in text and "unpluckable: 980" in text
    coco = json.loads(out.read_text())
    assert len(coco["images"]) == 200 and len(coco["annotations"]) == 1132
    n_visible = 0
    for a in coco["annotations"]:
        x, y, w, h = a["bbox"]
        for px, py, v in np.reshape(a["keypoints"], (-1, 3)):
            if v == 2:
                n_visible += 1
                assert x <= px <= x + w and y <= py <= y + h
            if v > 0:  # as Detectron-2 reads them (+0.5 px)
                assert x <= px + 0.5 <= x + w and y <= py + 0.5 <= y + h
    assert n_visible > 1000
    assert cv.coco_summary(coco)["keypoints_inside"] == 1.0


def test_cli_dyson(tmp_path, capsys):
    root = make_dyson(tmp_path / "d1", n=3)
    out = tmp_path / "d1.json"
    assert lab_main(["convert", "--format", "dyson", "--root", str(root), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "images: 3" in text and "berries: 6" in text and "pluckable: 3" in text
    assert len(json.loads(out.read_text())["images"]) == 3


def test_cli_bad_input_writes_nothing_or_skips(tmp_path, capsys):
    folder = tmp_path / "ann" / "test" / "json"
    folder.mkdir(parents=True)
    good = {"file_name": "/x/test/img/1.png", "height": 45, "width": 60, "annotations": [berry(10, 10, 12)]}
    (folder / "1.json").write_text(json.dumps(good))
    (folder / "2.json").write_text(json.dumps(dict(good, annotations=[dict(berry(1, 1, 5), keypoints=[0] * 12)])))
    out = tmp_path / "out.json"
    argv = ["convert", "--format", "sdi", "--annotations", str(tmp_path / "ann"), "--out", str(out)]
    assert lab_main(argv) != 0
    err = capsys.readouterr().err
    assert "2.json" in err and "12 key-point values, expected 15" in err
    assert not out.exists() and list(tmp_path.iterdir()) == [tmp_path / "ann"]
    assert lab_main(argv + ["--skip-bad"]) == 0
    text = capsys.readouterr().out
    assert "images: 1" in text and "bad files skipped: 1" in text and "2.json: annotation 0: 12 key-point values" in text


def test_cli_missing_image(tmp_path, capsys):
    images, anns = make_strawdi(tmp_path / "sdi", tmp_path / "ann", per_split={"test": 2})
    (images / "test" / "img" / "1.png").unlink()
    out = tmp_path / "out.json"
    argv = ["convert", "--format", "sdi", "--annotations", str(anns), "--images", str(images), "--out", str(out)]
    assert lab_main(argv) == 1 and not out.exists()
    assert "1.json: referenced image" in capsys.readouterr().err
    assert lab_main(["convert", "--format", "dyson", "--out", str(out)]) == 2


def test_real_zip_boxes_already_hold_keypoints():
    """The README's claim: the published boxes already enclose every annotated key-point;
    only Detectron-2's +0.5 px read makes the margin necessary."""
    res = ds.load_sdi(SDI_ZIP)
    c = cv.containment(res.records, margin=1.0)
    assert c["before"] == 1.0 and c["after"] == c["after_d2"] == 1.0
    assert c["raw_d2"] < 1.0


def test_convert_sources(tmp_path):
    d1 = make_dyson(tmp_path / "d1", n=2)
    d2 = make_dataset2(tmp_path / "d2", n=2)
    sources = {"dataset1": {"format": "dyson", "root": str(d1)},
               "dataset2": {"format": "sdi", "root": str(d2), "images": None},
               "sdi": {"format": "sdi-root", "root": str(SDI_ZIP.parent)}}
    res = cv.convert_sources(sources, out_dir=tmp_path / "coco", fractions=FRACTIONS, seed=0, root=tmp_path,
                             margin=1.0, skip_bad=False, label_min_iou=0.3)
    assert [res[n]["meta"]["total"]["images"] for n in sources] == [2, 6, 200]
    assert res["sdi"]["meta"]["images_available"] is False and res["dataset2"]["meta"]["images_available"]
    assert res["sdi"]["meta"]["missing_images"] == 200  # no pictures here: a counted warning
    assert res["sdi"]["meta"]["splits"]["test"]["berries"] == 1132 and res["sdi"]["meta"]["junk_skipped"]
    assert all(r["seconds"] > 0 for r in res.values())
    m = cv.stage_metrics(res, margin=1.0, machine="m")
    assert m["machine"] == "m" and m["sdi"]["berries"] == 1132 and m["sdi"]["berries_pluckable"] == 152
    assert m["sdi"]["boxes_clipped"] == 75  # the real test boxes that start at -1.0
    assert m["dataset1"]["images"] == 2 and m["dataset1"]["boxes_holding_keypoints_before"] == 0.0
    assert m["dataset1"]["boxes_holding_keypoints_after"] == m["dataset1"]["boxes_holding_keypoints_d2"] == 1.0
    assert m["dataset2"]["images_train"] + m["dataset2"]["images_val"] + m["dataset2"]["images_test"] == 6
    assert m["sdi"]["seconds_per_1000_berries"] == pytest.approx(1000 * res["sdi"]["seconds"] / 1132)
    assert not any(cv.output_problems(tmp_path / "coco", n) for n in sources)


def test_configured_missing_folder_fails_naming_it(tmp_path):
    d1 = make_dyson(tmp_path / "d1", n=1)
    for src in ({"format": "sdi-root", "root": str(tmp_path / "StrawDI_typo")},
                {"format": "sdi", "root": str(SDI_ZIP), "images": str(tmp_path / "pics_typo")}):
        with pytest.raises(FileNotFoundError, match="_typo"):
            cv.convert_sources({"dataset1": {"format": "dyson", "root": str(d1)}, "sdi": src}, out_dir=tmp_path / "coco",
                               fractions=FRACTIONS, seed=0, margin=1.0, skip_bad=False, label_min_iou=0.3)
        assert not (tmp_path / "coco").exists()  # nothing written, not even the good data set


def test_config_validation_and_sources():
    cfg = load_config(cv.ConvertConfig, None, section="convert")  # params.yaml's convert section
    assert cfg.box_margin_px == 1.0 and set(cfg.splits) == set(ds.SPLITS)
    assert cv.sources_from_config(cfg)["sdi"] == {"format": "sdi-root", "root": cfg.sdi_root}
    assert (project_root() / cfg.sdi_root / "test.zip").is_file()  # the default root: the published test split
    params = load_params("convert")
    with pytest.raises(ConfigError, match="convert.*unknown key 'box_margin'"):
        load_config(cv.ConvertConfig, section="convert", params={**params, "box_margin": 2})
    with pytest.raises(ConfigError, match="convert.*missing key 'box_margin_px'"):
        load_config(cv.ConvertConfig, section="convert", params={k: v for k, v in params.items() if k != "box_margin_px"})
    assert cfg.label_disagreement == "polygon"  # the published data's 4 disagreeing labels do not stop the stage
    with pytest.raises((ConfigError, ValueError), match="label_disagreement must be one of polygon, drop, error"):
        load_config(cv.ConvertConfig, section="convert", params={**params, "label_disagreement": "keep"})


@pytest.mark.slow
def test_notebook_runs_on_fixtures(tmp_path):
    """The stage notebook end to end, roots overridden to tiny fixtures (about 30 s)."""
    from lab.pipeline import run_notebook

    d1, d2 = make_dyson(tmp_path / "d1", n=3), make_dataset2(tmp_path / "d2", n=3)
    html = run_notebook(project_root() / "notebooks" / "02_dataset_conversion.ipynb", tmp_path / "02.html",
                        section="convert", progress=False,
                        parameters={"dataset1_root": str(d1), "dataset2_root": str(d2),
                                    "out_dir": str(tmp_path / "coco"), "metrics": str(tmp_path / "m.json")})
    assert html.exists() and "<script src=\"http" not in html.read_text()
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["sdi"]["berries"] == 1132 and m["dataset1"]["images"] == 3 and m["dataset2"]["images"] == 9
    assert m["sdi"]["boxes_holding_keypoints_after"] == 1.0 and m["sdi"]["seconds_per_1000_berries"] > 0


# ----------------------------------------------------------------------------- the notebook's report helpers

def _meta(images=(2, 1, 1), berries=(3, 1, 2)):
    splits = {s: {"images": i, "berries": b, "per_class": {"pluckable": b, "unpluckable": 0}}
              for s, i, b in zip(ds.SPLITS, images, berries)}
    total = {"images": sum(images), "berries": sum(berries), "keypoints_inside": 1.0, "keypoints_inside_d2": 1.0,
             "visible_outside": 0, "per_class": {"pluckable": sum(berries), "unpluckable": 0}}
    return {"total": total, "splits": splits, "keypoint_names": list(schema.KEYPOINT_NAMES),
            "oks_sigmas": list(schema.OKS_SIGMAS), "images_available": False, "missing_images": 4,
            "label_masks": {"train": 2, "val": 0, "test": 1}, "split_from_folders": True, "junk_skipped": 5,
            "bad_skipped": [{"file": "x.json", "problem": "bad"}]}


def test_source_and_metrics_tables():
    t = cv.source_table({"a": {"root": "r/a"}}, {"a": _meta()})
    assert t.loc["a"].to_dict() == {"root": "r/a", "images available": False, "images missing": 4, "label masks": 3,
                                    "berries of no class": 0, "splits from folders": True, "archive junk skipped": 5, "bad files skipped": 1}
    m = cv.metrics_table({"machine": "m", "a": {"images": 4, "berries": 6, "seconds": 2.0,
                                                "seconds_per_1000_berries": 333.0, "junk_skipped": 1}})
    assert list(m.index) == ["a"] and list(m.columns) == ["images", "berries", "seconds", "seconds_per_1000_berries"]
    assert m.loc["a", "berries"] == 6 and m.loc["a", "seconds_per_1000_berries"] == 333.0


def test_read_outputs_visibility_and_examples(tmp_path):
    kp = [1, 1, 2, 2, 2, 1, 0, 0, 0, 3, 3, 2, 4, 4, 2]  # picking point, left and right grasp visible, top occluded
    coco = {"images": [], "annotations": [{"keypoints": kp}, {"keypoints": kp}]}
    for s in ds.SPLITS:
        (tmp_path / "d").mkdir(exist_ok=True)
        (tmp_path / "d" / f"{s}.json").write_text(json.dumps(coco if s == "val" else {"images": [], "annotations": []}))
    cocos = cv.read_outputs(tmp_path, ["d"])
    assert list(cocos) == ["d"] and cocos["d"]["val"] == coco and cocos["d"]["train"]["annotations"] == []
    vis = cv.visibility_by_dataset(cocos)
    assert vis.loc[("d", "top"), "v1 occluded"] == 2 and vis.loc[("d", "bottom"), "v0 not annotated"] == 2
    assert vis.loc[("d", "picking_point"), "annotated %"] == 100.0 and vis.loc[("d", "bottom"), "annotated %"] == 0.0
    # examples: the first split with images, one image per picture group, at most n
    images = [{"id": 7, "group": 1}, {"id": 8, "group": 1}, {"id": 9, "group": 2}, {"id": 10}]
    splits = {"train": {"images": []}, "val": {"images": images, "info": {"image_root": "pics"}}, "test": {"images": [{"id": 1}]}}
    c, ids, root = cv.example_images(tmp_path, "d", splits, n=5)
    assert c is splits["val"] and ids == [7, 9, 10] and root == (tmp_path / "d" / "pics").resolve()
    assert cv.example_images(tmp_path, "d", splits, n=2)[1] == [7, 9]


def test_containment_table(tmp_path):
    from types import SimpleNamespace

    res = ds.load_dyson(make_dyson(tmp_path / "d1", n=2))
    t = cv.containment_table({"d1": {"loaded": SimpleNamespace(records=res.records)}}, margin=1.0)
    assert list(t.columns) == ["boxes", "before growing", "after growing", "after, as Detectron-2 reads",
                               "before, as Detectron-2 reads"]
    assert t.loc["d1"].tolist() == [4.0, 0.0, 1.0, 1.0, 0.0]


def test_check_conversion(tmp_path, monkeypatch):
    monkeypatch.setattr(cv.report, "output_problems", lambda out, name: [])
    cv.check_conversion({"a": _meta()}, tmp_path, sdi_splits={}, skip_bad=False)  # passes
    for change in ({"images": 0}, {"keypoints_inside_d2": 0.5}, {"images": 5}, {"visible_outside": 1}):
        meta = _meta()
        meta["total"].update(change)
        with pytest.raises(AssertionError, match="^a$"):
            cv.check_conversion({"a": meta}, tmp_path, sdi_splits={}, skip_bad=False)
    meta = _meta()
    meta["missing_images"] = 0  # no images and none counted missing
    with pytest.raises(AssertionError, match="^a$"):
        cv.check_conversion({"a": meta}, tmp_path, sdi_splits={}, skip_bad=False)
    meta = _meta()
    meta["oks_sigmas"] = [0.1] * 5
    with pytest.raises(AssertionError):
        cv.check_conversion({"a": meta}, tmp_path, sdi_splits={}, skip_bad=False)
    monkeypatch.setattr(cv.report, "output_problems", lambda out, name: [f"p{i}" for i in range(9)])
    with pytest.raises(AssertionError, match=r"\['p0', 'p1', 'p2', 'p3', 'p4'\]"):
        cv.check_conversion({"a": _meta()}, tmp_path, sdi_splits={}, skip_bad=False)
    # the published SDI test zip: its counts must be the published ones (unless files were skipped)
    monkeypatch.setattr(cv.report, "output_problems", lambda out, name: [])
    sdi = {"test": {"annotations": SDI_ZIP}}
    with pytest.raises(AssertionError):
        cv.check_conversion({"sdi": _meta()}, tmp_path, sdi_splits=sdi, skip_bad=False)
    cv.check_conversion({"sdi": _meta()}, tmp_path, sdi_splits=sdi, skip_bad=True)
    meta = _meta(images=(0, 0, 200), berries=(0, 0, 1132))
    meta["splits"]["test"]["per_class"] = {"pluckable": 152, "unpluckable": 980}
    cv.check_conversion({"sdi": meta}, tmp_path, sdi_splits=sdi, skip_bad=False)
