"""Loaders: real layouts (Dyson / P1 Dataset-1, StrawDI, the imanlab zip) and the synthetic ones."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from _datasets_fixtures import AUTHORS, berry, make_dataset2, make_dyson, make_strawdi
from lab import datasets as ds
from lab.camera import CameraModel
from lab.config import project_root
from lab.masks import segmentation_to_mask

SDI_ZIP = project_root() / "data" / "raw" / "sdi_keypoints" / "test.zip"


def _record(anns, **kw):
    rec = {"file_name": f"{AUTHORS}/test/img/1.png", "image_id": 1, "height": 45, "width": 60, "annotations": anns}
    rec.update(kw)
    return rec


def _write(folder: Path, name: str, obj) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


def test_is_junk():
    assert ds.is_junk("__MACOSX/test/json/._12.json")
    assert ds.is_junk("test/json/._12.json")
    assert ds.is_junk("test/.DS_Store")
    assert not ds.is_junk("test/json/12.json")


def test_real_zip_counts_and_junk():
    res = ds.load_sdi(SDI_ZIP)
    assert len(res.records) == 200 and res.n_berries == 1132
    cats = [a["category_id"] for r in res.records for a in r["annotations"]]
    assert cats.count(0) == 152 and cats.count(1) == 980
    assert res.junk and all(ds.is_junk(j) for j in res.junk)
    assert any(j.endswith(".DS_Store") for j in res.junk)
    assert sum(j.startswith("__MACOSX/") for j in res.junk) >= 200
    assert {r["split"] for r in res.records} == {"test"}
    r = res.records[0]
    assert r["original_file_name"].startswith("/data/picking_point/StrawDI_Db1/test/img/")
    assert Path(r["file_name"]).parts[-3:-1] == ("test", "img") and not r["image_available"]


def test_zip_with_junk_and_folder_read_alike(tmp_path):
    rec = _record([berry(10, 10, 12)])
    zpath = tmp_path / "a.zip"
    with zipfile.ZipFile(zpath, "w") as zf:
        zf.writestr("test/json/1.json", json.dumps(rec))
        zf.writestr("__MACOSX/test/json/._1.json", b"\x00\x05\x16\x07 not json")
        zf.writestr("test/.DS_Store", b"\x00\x00")
    res = ds.load_sdi(zpath)
    assert len(res.records) == 1 and len(res.junk) == 2
    _write(tmp_path / "f" / "test" / "json", "1.json", rec)
    _write(tmp_path / "f" / "test" / "json", "._1.json", "\x00binary")
    res2 = ds.load_sdi(tmp_path / "f")
    assert len(res2.records) == 1 and len(res2.junk) == 1
    assert res2.records[0]["annotations"] == res.records[0]["annotations"]


def test_remap_authors_path_onto_local_strawdi_root(tmp_path):
    images, anns = make_strawdi(tmp_path / "StrawDI_Db1", tmp_path / "ann")
    res = ds.load_sdi(anns, images=images)
    assert len(res.records) == 6
    assert {r["split"] for r in res.records} == {"train", "val", "test"}
    for r in res.records:
        p = Path(r["file_name"])
        assert p.exists() and p.is_relative_to(images) and r["image_available"]
        assert p.parent.parent.name == r["split"]
        label = ds.read_instance_mask(r["label_file"])
        inst = ds.instances_from_mask(label)
        assert [i["instance"] for i in inst] == [1, 2]
        assert inst[0]["bbox"] == [10, 10, 22, 22] and inst[0]["area"] == 144


def test_instances_from_mask_polygon():
    m = np.zeros((20, 20), np.int32)
    m[5:15, 2:8] = 7
    (inst,) = ds.instances_from_mask(m)
    assert inst["bbox"] == [2, 5, 8, 15] and inst["area"] == 60
    poly = np.reshape(inst["segmentation"][0], (-1, 2))
    # the polygon hugs the pixel edges (1/8 px inside), so that COCO rasterisation gives the mask back
    assert poly[:, 0].min() == 2.125 and poly[:, 0].max() == 7.875 and poly[:, 1].max() == 14.875
    assert np.array_equal(segmentation_to_mask(inst["segmentation"], 20, 20), m == 7)


def test_synthetic_dataset2_uses_the_sdi_code_path(tmp_path):
    root = make_dataset2(tmp_path / "d2")
    res = ds.load_sdi(root)
    assert len(res.records) == 9 and res.n_berries == 18
    assert all(r["image_available"] and Path(r["file_name"]).exists() for r in res.records)
    assert {r["group"] for r in res.records} == {"100", "101", "102"}
    assert all(r["split"] is None for r in res.records)
    assert {r["illumination"] for r in res.records} == {"normal", "low", "high"}
    # the same through the dispatcher with the images root named explicitly
    res2 = ds.load_dataset("sdi", root / "json", images=root)
    assert [r["file_name"] for r in res2.records] == [r["file_name"] for r in res.records]


def test_dyson_layout_reads_side_files_and_weights(tmp_path):
    root = make_dyson(tmp_path / "d1", n=3)
    res = ds.load_dyson(root)
    assert len(res.records) == 3 and res.junk == [".DS_Store"]
    r = res.records[1]
    assert Path(r["file_name"]).name == "0001_rgb.png" and Path(r["file_name"]).exists()
    for key in ("depth_file", "label_file", "truth_file", "bgremoved_file", "pc_file"):
        assert Path(r[key]).exists(), key
    assert [a["weight_g"] for a in r["annotations"]] == [21.0, 8.5]
    depth = ds.read_depth(r["depth_file"])
    assert depth.dtype == np.uint16 and depth.shape == (48, 64) and depth[0, 0] == 401
    assert ds.read_label(r["label_file"]).shape == (2, 7)
    # the *_truth.json side file is never taken for an annotation
    assert all(not Path(x["source"]).name.endswith("_truth.json") for x in res.records)


def test_dyson_missing_annotation(tmp_path):
    root = make_dyson(tmp_path / "d1", n=2)
    (root / "0001.json").unlink()
    with pytest.raises(ds.AnnotationError, match="0001_rgb.png: no annotation file 0001.json"):
        ds.load_dyson(root)
    res = ds.load_dyson(root, skip_bad=True)
    assert len(res.records) == 1 and len(res.skipped) == 1


CAM = {"fx": 600.0, "fy": 610.0, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48}


def test_dataset1_stems(tmp_path):
    root = make_dyson(tmp_path / "d1", n=3)
    assert ds.dataset1_stems(root) == ["0000", "0001", "0002"]
    with pytest.raises(FileNotFoundError, match="missing: no such Dataset-1 folder"):
        ds.dataset1_stems(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="empty: no <stem>_rdepth.npy"):
        ds.dataset1_stems(tmp_path / "empty")


def test_read_dataset1_sample_with_params_camera(tmp_path):
    root = make_dyson(tmp_path / "d1", n=2)
    s = ds.read_dataset1_sample(root, "0001", camera=CAM)
    assert isinstance(s, ds.Dataset1Sample) and s.stem == "0001" and s.image_id == 1
    assert s.rgb.shape == (48, 64, 3) and s.rgb.dtype == np.uint8
    assert s.depth.dtype == np.uint16 and s.depth[0, 0] == 401
    assert (s.height, s.width) == (48, 64)
    assert s.camera.fy == 610.0 and s.camera.image_size == (64, 48) and s.camera.is_pinhole
    assert s.weights == {1: 21.0, 2: 8.5} and s.truth == {}
    assert [a["berry_id"] for a in s.annotations] == [1, 2]
    assert set(s.paths) == {"depth", "annotation", "truth", "label", "rgb"}
    # the same camera as a CameraModel; without the image
    s2 = ds.read_dataset1_sample(root, "0001", camera=CameraModel.from_params(CAM), rgb=False)
    assert s2.rgb is None and "rgb" not in s2.paths and np.array_equal(s2.camera.K, s.camera.K)
    # a params mapping without the image size (weight.camera): the sample's size
    s3 = ds.read_dataset1_sample(root, "0001", camera={k: CAM[k] for k in ("fx", "fy", "cx", "cy")}, rgb=False)
    assert s3.camera.image_size == (64, 48) and s3.camera.fx == 600.0


@pytest.mark.parametrize("layout", ["synth", "intrinsics_fx", "nested", "K"])
def test_read_dataset1_sample_camera_from_truth(tmp_path, layout):
    root = make_dyson(tmp_path / "d1", n=1)
    K = [[500.0, 0.0, 30.0], [0.0, 505.0, 20.0], [0.0, 0.0, 1.0]]
    fx = {"fx": 500.0, "fy": 505.0, "cx": 30.0, "cy": 20.0}
    truth = {
        "synth": {"camera": {**fx, "width": 64, "height": 48}},  # lab.synth.dataset1 writes this
        "intrinsics_fx": {"intrinsics": fx},  # no image size: the sample's
        "nested": {"camera": {"intrinsics": fx}},
        "K": {"K": K},
    }[layout]
    berries = [{"berry_id": 1, "weight_g": 99.0, "volume_cm3": 90.0}, {"berry_id": 2, "weight_g": 7.0}]
    (root / "0000_truth.json").write_text(json.dumps({**truth, "berries": berries}))
    s = ds.read_dataset1_sample(root, "0000", camera=CAM)  # the truth's camera wins
    assert s.camera.K.tolist() == K and s.camera.image_size == (64, 48)
    assert s.truth[1]["volume_cm3"] == 90.0 and set(s.truth) == {1, 2}
    assert s.weights == {1: 20.0, 2: 8.5}  # label.npy wins over the truth
    (root / "0000_label.npy").unlink()
    assert ds.read_dataset1_sample(root, "0000", rgb=False).weights == {1: 99.0, 2: 7.0}


def test_read_dataset1_sample_bad_files_name_the_file(tmp_path):
    root = make_dyson(tmp_path / "d1", n=1)
    with pytest.raises(ValueError, match=r"0000_truth\.json: no camera intrinsics"):
        ds.read_dataset1_sample(root, "0000")
    np.save(root / "0000_label.npy", np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"0000_label\.npy: label must have 7 columns"):
        ds.read_dataset1_sample(root, "0000", camera=CAM)
    np.save(root / "0000_rdepth.npy", np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError, match=r"0000_rdepth\.npy: depth must be uint16"):
        ds.read_dataset1_sample(root, "0000", camera=CAM)
    np.save(root / "0000_rdepth.npy", np.zeros((4, 4, 1), np.uint16))
    with pytest.raises(ValueError, match=r"0000_rdepth\.npy: depth must be 2-D"):
        ds.read_dataset1_sample(root, "0000", camera=CAM)
    np.save(root / "0000_rdepth.npy", np.zeros((48, 64), np.uint16))
    (root / "0000.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"0000\.json: annotation JSON missing"):
        ds.read_dataset1_sample(root, "0000", camera=CAM)


def test_read_depth_rejects_float(tmp_path):
    np.save(tmp_path / "d.npy", np.zeros((4, 4), float))
    with pytest.raises(ValueError, match="uint16"):
        ds.read_depth(tmp_path / "d.npy")


BAD = {
    "not valid JSON": "{not json",
    "13 key-point values, expected 15": _record([dict(berry(10, 10, 12), keypoints=[1.0] * 13)]),
    "polygon 0 has 2 points, needs at least 3": _record([dict(berry(10, 10, 12), segmentation=[[1, 1, 5, 5]])]),
    "has x1 < x0": _record([dict(berry(10, 10, 12), bbox=[20, 10, 12, 22])]),
    "category_id 5": _record([dict(berry(10, 10, 12), category_id=5)]),
    "missing key 'annotations'": {"file_name": "x.png", "height": 1, "width": 1},
}


@pytest.mark.parametrize("problem", list(BAD))
def test_bad_input_names_file_and_problem(tmp_path, problem):
    folder = tmp_path / "ann"
    _write(folder, "1.json", _record([berry(10, 10, 12)]))
    bad = _write(folder, "2.json", BAD[problem])
    with pytest.raises(ds.AnnotationError, match=problem.replace("(", r"\(")) as err:
        ds.load_sdi(folder)
    assert err.value.path == str(bad) and str(bad) in str(err.value)
    res = ds.load_sdi(folder, skip_bad=True)
    assert len(res.records) == 1 and res.skipped[0][0] == str(bad) and problem in res.skipped[0][1]


def test_missing_image_is_an_error_only_with_images(tmp_path):
    images, anns = make_strawdi(tmp_path / "img", tmp_path / "ann", per_split={"test": 2})
    (images / "test" / "img" / "2.png").unlink()
    assert len(ds.load_sdi(anns).records) == 2  # no image root given: nothing checked
    with pytest.raises(ds.AnnotationError, match=r"2\.json: referenced image .*2\.png.* not found"):
        ds.load_sdi(anns, images=images)
    res = ds.load_sdi(anns, images=images, skip_bad=True)
    assert len(res.records) == 1 and "not found" in res.skipped[0][1]


def test_register_datasets(tmp_path):
    pytest.importorskip("detectron2")
    from detectron2.data import DatasetCatalog, MetadataCatalog

    from lab import conversion, schema

    root = make_dyson(tmp_path / "d1", n=4)
    conversion.convert_dataset("fixture", ds.load_dyson(root), out_dir=tmp_path / "coco",
                               fractions={"train": 0.5, "val": 0.25, "test": 0.25}, seed=0, root=tmp_path,
                               margin=1.0)
    names = ds.register_datasets(tmp_path / "coco", prefix="labtest", image_root=tmp_path)
    assert names == ["labtest_fixture_train", "labtest_fixture_val", "labtest_fixture_test"]
    assert ds.register_datasets(tmp_path / "coco", prefix="labtest", image_root=tmp_path) == names  # re-register
    meta = MetadataCatalog.get("labtest_fixture_train")
    assert meta.thing_classes == list(schema.CLASSES)
    assert meta.keypoint_names == list(schema.KEYPOINT_NAMES)
    assert meta.keypoint_flip_map == [("left_grasp", "right_grasp")]
    assert len(meta.keypoint_connection_rules) == len(schema.SKELETON)
    dicts = DatasetCatalog.get("labtest_fixture_train")
    assert len(dicts) == 2 and Path(dicts[0]["file_name"]).exists()
    ann = dicts[0]["annotations"][0]
    assert ann["category_id"] == 0  # contiguous again: pluckable
    x, y, w, h = ann["bbox"]
    kp = np.reshape(ann["keypoints"], (-1, 3))
    # Detectron-2 shifted key-points by +0.5 px: still inside the grown box
    assert np.all((kp[:, 0] >= x) & (kp[:, 0] <= x + w) & (kp[:, 1] >= y) & (kp[:, 1] <= y + h))
    for n in names:
        DatasetCatalog.remove(n)
        MetadataCatalog.remove(n)
