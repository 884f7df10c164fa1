"""Tests of lab.synth.dataset2: reading the real StrawDI key-point annotations and rendering Dataset-2."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from dataclasses import replace

from lab.synth import dataset2
from lab.masks import segmentation_to_mask
from lab.params import ConfigError, load_config
from lab.schema import PLUCKABLE, UNPLUCKABLE

ROOT = Path(__file__).resolve().parents[1]
REAL_ZIP = ROOT / "data" / "raw" / "sdi_keypoints" / "test.zip"


CFG = load_config(dataset2.Synth2Config, None, section="synth2")  # params.yaml's synth2 section


def _cfg(z, out, **kw) -> dataset2.Synth2Config:
    return replace(CFG, annotations=str(z), out_dir=str(out), **{"workers": 1, "limit": None, **kw})


def _mask(ann, shape):
    return segmentation_to_mask(ann["segmentation"], *shape)


def _square(x0, y0, s):
    return [x0, y0, x0 + s, y0, x0 + s, y0 + s, x0, y0 + s]


def _berry(cat, x0, y0, s, *, top=True):
    """A square 'berry' with key-points above (picking point), at the top edge and bottom."""
    cx = x0 + s / 2
    kp = [cx, y0 - 30, 2, cx, y0, 2 if top else 0, cx, y0 + s, 2, x0, y0 + s / 2, 2, x0 + s, y0 + s / 2, 2]
    return {"bbox": [x0, y0 - 30, x0 + s, y0 + s], "bbox_mode": 0, "segmentation": [_square(x0, y0, s)],
            "category_id": cat, "keypoints": kp}


def _record(stem="7", anns=None, h=240, w=320):
    return {"file_name": f"/data/picking_point/StrawDI_Db1/test/img/{stem}.png", "image_id": int(stem),
            "height": h, "width": w,
            "annotations": anns if anns is not None else [_berry(PLUCKABLE, 60, 80, 70), _berry(UNPLUCKABLE, 190, 90, 60)]}


def _zip(tmp_path, files: dict[str, bytes | str]) -> Path:
    path = tmp_path / "ann.zip"
    with zipfile.ZipFile(path, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    return path


def test_junk_is_skipped_and_counted(tmp_path):
    z = _zip(tmp_path, {
        "test/json/7.json": json.dumps(_record("7")),
        "test/json/10.json": json.dumps(_record("10")),
        "__MACOSX/test/json/._7.json": b"\x00\x05\x16\x07 not json",
        "test/.DS_Store": b"\x00\x00\x00\x01Bud1",
        "test/json/._10.json": b"\x00\x05\x16\x07",
        "test/notes.txt": "hello",
    })
    recs, skipped = dataset2.read_sdi_annotations(z)
    assert [Path(r["file_name"]).stem for r in recs] == ["7", "10"]  # natural order
    # lab.datasets' junk rule: a non-JSON file (notes.txt) is neither an annotation nor junk
    assert skipped == {"macosx": 1, "ds_store": 1, "appledouble": 1}
    # the same from a folder
    d = tmp_path / "dir"
    with zipfile.ZipFile(z) as zf:
        zf.extractall(d)
    recs2, skipped2 = dataset2.read_sdi_annotations(d)
    # a folder is read in its json/ folders only: junk elsewhere is not even looked at
    assert recs2 == recs and skipped2 == {"macosx": 0, "ds_store": 0, "appledouble": 1}


@pytest.mark.skipif(not REAL_ZIP.exists(), reason="real annotations not present")
def test_real_zip_counts():
    recs, skipped = dataset2.read_sdi_annotations(REAL_ZIP)
    cats = [a["category_id"] for r in recs for a in r["annotations"]]
    assert len(recs) == 200
    assert len(cats) == 1132
    assert cats.count(PLUCKABLE) == 152 and cats.count(UNPLUCKABLE) == 980
    assert skipped["macosx"] == 203 and skipped["ds_store"] == 1


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda raw: b"{not json", "not valid JSON"),
        (lambda raw: raw.replace(b'"keypoints": [', b'"keypoints": [1, ', 1), "16 key-point values, expected 15"),
        (lambda raw: json.dumps(_record("5", [dict(_berry(0, 10, 10, 20), segmentation=[[1, 1, 5, 5]])])).encode(),
         "polygon 0 has 2 points, needs at least 3"),
        (lambda raw: json.dumps(_record("5", [dict(_berry(0, 10, 10, 20), bbox=[30, 0, 10, 40])])).encode(),
         "x1 < x0"),
    ],
)
def test_bad_file_names_the_file(tmp_path, mutate, message):
    good = json.dumps(_record("5")).encode()
    z = _zip(tmp_path, {"test/json/4.json": json.dumps(_record("4")), "test/json/5.json": mutate(good)})
    with pytest.raises(ValueError, match=message) as err:
        dataset2.read_sdi_annotations(z)
    assert "test/json/5.json" in str(err.value)


def test_paint_order_far_to_near():
    anns = [{"bbox": [0, 0, 1, 50]}, {"bbox": [0, 0, 1, 10]}, {"bbox": [0, 0, 1, 30]}]
    assert dataset2.paint_order(anns) == [1, 2, 0]


def test_berry_painted_inside_its_polygon():
    rec = _record()
    green_only = replace(CFG.render, ripeness_unpluckable=[0.0, 0.05], shoulder_paleness=[0.0, 0.0])
    scene = dataset2.render_scene(rec, rng=np.random.default_rng(0), render=green_only, camera=CFG.camera)
    img = scene.image
    assert img.shape == (240, 320, 3) and scene.part.shape == scene.inst.shape == (240, 320)
    red = img[..., 0] - img[..., 1]
    inside = _mask(rec["annotations"][0], (240, 320))
    # a ring just outside the pluckable berry, away from its calyx, stem and the other berry
    grown = _mask({"segmentation": [_square(48, 68, 94)]}, (240, 320))
    ring = grown & ~inside
    ring[:95] = False
    assert red[inside].mean() > red[ring].mean() + 30
    # the lower half of the polygon (below the calyx) is red flesh, pixel by pixel, and labelled so
    lower = inside.copy()
    lower[:120] = False
    assert np.mean(red[lower] > 30) > 0.9
    assert (scene.part[lower] == dataset2.PARTS.index("flesh")).all() and (scene.inst[lower] == 0).all()
    # the (green) unpluckable berry is not red like the pluckable one
    inside_u = _mask(rec["annotations"][1], (240, 320))
    inside_u[:110] = False
    assert red[inside_u].mean() < red[lower].mean() - 60


def test_illumination_orders_brightness():
    scene = dataset2.render_scene(_record(), rng=np.random.default_rng(3), render=CFG.render, camera=CFG.camera).image
    b = {lv: dataset2.mean_brightness(dataset2.apply_illumination(scene, lv, rng=np.random.default_rng(1),
                                                                light=CFG.light, camera=CFG.camera))
         for lv in dataset2.ILLUMINATIONS}
    assert b["low"] < b["normal"] < b["high"]
    with pytest.raises(ValueError, match="unknown illumination"):
        dataset2.apply_illumination(scene, "dusk", rng=np.random.default_rng(1), light=CFG.light, camera=CFG.camera)


def test_kelvin_to_rgb_warm_is_red():
    warm, cool = dataset2.kelvin_to_rgb(3000), dataset2.kelvin_to_rgb(9000)
    assert warm[0] > cool[0] and warm[2] < cool[2]


def test_synthesize_layout_and_determinism(tmp_path):
    recs = {f"test/json/{s}.json": json.dumps(_record(s)) for s in ("3", "11", "2")}
    z = _zip(tmp_path, {**recs, "__MACOSX/test/json/._3.json": b"x"})
    out = tmp_path / "ds2"
    idx = dataset2.synthesize_dataset2(_cfg(z, out, seed=5, limit=2, illuminations=["normal", "high"]), progress=False)
    assert idx["n_source_images"] == 2 and idx["n_images"] == 4 and idx["skipped"]["macosx"] == 1
    names = sorted(p.name for p in (out / "img").iterdir())
    assert names == ["2_high.png", "2_normal.png", "3_high.png", "3_normal.png"]  # natural order, limit 2
    d = json.loads((out / "json" / "3_high.json").read_text())
    assert d["file_name"] == "img/3_high.png" and d["illumination"] == "high"
    assert d["source_file_name"] == "/data/picking_point/StrawDI_Db1/test/img/3.png"
    assert d["annotations"] == _record("3")["annotations"]
    assert (out / d["file_name"]).is_file()
    ids = {json.loads(p.read_text())["image_id"] for p in (out / "json").iterdir()}
    assert len(ids) == 4
    assert json.loads((out / "index.json").read_text())["n_images"] == 4
    import cv2
    img = cv2.imread(str(out / "img" / "3_high.png"))
    assert img.shape == (240, 320, 3)
    # same seed -> same bytes, whatever the limit; another seed -> another picture
    out2 = tmp_path / "ds2b"
    dataset2.synthesize_dataset2(_cfg(z, out2, seed=5, illuminations=["high"]), progress=False)
    assert (out / "img" / "3_high.png").read_bytes() == (out2 / "img" / "3_high.png").read_bytes()
    out3 = tmp_path / "ds2c"
    dataset2.synthesize_dataset2(_cfg(z, out3, seed=6, limit=2, illuminations=["high"]), progress=False)
    assert (out / "img" / "3_high.png").read_bytes() != (out3 / "img" / "3_high.png").read_bytes()
    # the whole folder is a DVC output: a rerun (any worker count) must give the same bytes
    out4 = tmp_path / "ds2d"
    again = dataset2.synthesize_dataset2(_cfg(z, out4, seed=5, limit=2, illuminations=["normal", "high"], workers=2),
                                        progress=False)
    assert "wall_seconds" in again  # timings are returned, not written
    on_disk = json.loads((out4 / "index.json").read_text())
    assert "wall_seconds" not in on_disk and "workers" not in on_disk
    assert not {"render_s", "seconds", "cpu_seconds"} & set(on_disk["images"][0])
    bench, brightness, metrics = dataset2.dataset2_summary(again, out_dir=out4, machine="m")
    assert metrics["n_images"] == 4 and metrics["skipped_junk"] == 1 and bench["machine"] == "m"
    rows = again["images"]
    assert brightness["high"] == pytest.approx(np.mean([r["mean_brightness"] for r in rows if r["illumination"] == "high"]))
    assert metrics["disk_mb"] == pytest.approx(sum(f.stat().st_size for f in out4.rglob("*") if f.is_file()) / 1e6)
    for f in sorted(p for p in out.rglob("*") if p.is_file()):
        assert f.read_bytes() == (out4 / f.relative_to(out)).read_bytes(), f.name


def test_synthesize_is_atomic_on_error(tmp_path, monkeypatch):
    z = _zip(tmp_path, {"test/json/1.json": json.dumps(_record("1")), "test/json/2.json": json.dumps(_record("2"))})
    out = tmp_path / "ds2"
    dataset2.synthesize_dataset2(_cfg(z, out, seed=1, illuminations=["normal"]), progress=False)
    before = sorted(p.name for p in (out / "img").iterdir())
    with pytest.raises(ValueError, match="unknown illumination"):
        dataset2.synthesize_dataset2(_cfg(z, out, seed=1, illuminations=["dusk"]), progress=False)
    from lab.synth.dataset2 import synthesize as ds2

    real = ds2._render_one
    calls = []

    def failing(job):
        calls.append(job)
        if len(calls) == 2:
            raise RuntimeError("disk full")
        return real(job)

    monkeypatch.setattr(ds2, "_render_one", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        dataset2.synthesize_dataset2(_cfg(z, out, seed=1, illuminations=["normal", "low"]), progress=False)
    assert sorted(p.name for p in (out / "img").iterdir()) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds2")]


def test_config_validation_names_the_key():
    params = {"seed": 1, "annotations": "a.zip", "out_dir": "o", "metrics": "m.json", "limit": None,
              "illuminations": ["normal"], "workers": 1, "png_compression": 1,
              "render": dict(vars(CFG.render)), "camera": dict(vars(CFG.camera)),
              "light": {k: dict(vars(v)) for k, v in CFG.light.items()}}
    assert load_config(dataset2.Synth2Config, section="synth2", params=params).light["low"].target_luma == CFG.light["low"].target_luma
    with pytest.raises(ConfigError, match="synth2.*unknown key 'typo'"):
        load_config(dataset2.Synth2Config, section="synth2", params={**params, "typo": 1})
    with pytest.raises(ConfigError, match="synth2.*missing key.*dust_density"):
        load_config(dataset2.Synth2Config, section="synth2", params={**params, "render": {k: v for k, v in params["render"].items() if k != "dust_density"}})
    with pytest.raises(ConfigError, match="jpeg_quality"):
        load_config(dataset2.Synth2Config, section="synth2", params={**params, "camera": {**params["camera"], "jpeg_quality": [90, 80]}})
    with pytest.raises(ConfigError, match="ripeness_pluckable"):
        load_config(dataset2.Synth2Config, section="synth2", params={**params, "render": {**params["render"], "ripeness_pluckable": [0.5, 1.5]}})
    with pytest.raises(ConfigError, match="synth2.*missing key.*'seed'"):
        load_config(dataset2.Synth2Config, section="synth2", params={k: v for k, v in params.items() if k != "seed"})


# ----------------------------------------------------------------------------- the notebook's report helpers

def test_source_tables():
    a, b = _record("7"), _record("8", anns=[_berry(PLUCKABLE, 20, 50, 40, top=False)])
    t = dataset2.source_table([a, b], {"macosx": 2, "non_json": 0})
    assert t.iloc[0].to_dict() == {"images": 2, "berries": 3, "pluckable": 2, "unpluckable": 1, "max berries / image": 2,
                                   "skipped macosx": 2, "skipped non_json": 0}
    v = dataset2.source_visibility([a, b])
    assert v.columns.tolist() == ["not annotated (v=0)", "occluded (v=1)", "visible (v=2)"]
    assert v.loc["top"].tolist() == [1, 0, 2] and v.loc["picking_point"].tolist() == [0, 0, 3]


def test_per_light_table_and_examples():
    import pandas as pd

    rows = pd.DataFrame({"stem": ["2", "2", "1", "1", "3", "3"], "illumination": ["low", "high"] * 3,
                         "file_name": [f"img/{i}.png" for i in range(6)], "n_berries": [2, 2, 1, 1, 3, 3],
                         "n_pluckable": [0, 0, 1, 1, 1, 1], "n_unpluckable": [2, 2, 0, 0, 2, 2],
                         "mean_brightness": [60.0, 160.0, 70.0, 170.0, 80.0, 180.0]})
    t = dataset2.per_light_table(rows)
    assert t.index.tolist() == ["low", "high"]  # the lights' order, not sorted
    assert t.loc["low"].tolist() == [3, 6, 2, 4, 70.0, 10.0] and t.loc["high", "mean_brightness"] == 170.0
    recs = [_record("1", anns=[_berry(PLUCKABLE, 20, 50, 40)]),
            _record("2", anns=[_berry(UNPLUCKABLE, 20, 50, 40)] * 2),
            _record("3", anns=[_berry(UNPLUCKABLE, 20, 50, 40)] * 2 + [_berry(PLUCKABLE, 120, 50, 40)])]
    ex = dataset2.pick_examples(recs, rows)
    assert ex.stems == ["2", "1", "3"] and ex.counts == {"2": 2, "1": 1, "3": 3} and ex.has_ripe == ["1", "3"]
    assert ex.examples == ["3", "1", "2"]  # the most crowded, then the pluckable ones, then the first, no repeats
    assert ex.closeup == "1" and ex.by_stem["2"] is recs[1]
    none_ripe = dataset2.pick_examples(recs[1:2], rows[rows.stem == "2"])
    assert none_ripe.examples == ["2"] and none_ripe.closeup == "2"


def test_pictures_closeups_keypoints_and_luma(tmp_path):
    import cv2

    (tmp_path / "img").mkdir()
    pic = np.zeros((240, 320, 3), np.uint8)
    pic[:, :160] = (10, 20, 30)  # RGB
    pic[:, 160:] = (200, 100, 50)
    cv2.imwrite(str(tmp_path / "img" / "7_low.png"), pic[..., ::-1])
    cv2.imwrite(str(tmp_path / "img" / "7_high.png"), np.full((240, 320, 3), 255, np.uint8))
    assert np.array_equal(dataset2.load_picture(tmp_path, "7", "low"), pic)
    rec = _record("7")
    drawn = dataset2.annotated_picture(tmp_path, rec, "low")
    assert drawn.shape == pic.shape and (drawn != pic).any()
    # the largest box of each class, 25 px around (clipped at 0 on the top and left)
    crops = dataset2.closeups(pic, rec)
    assert crops[0].shape == (30 + 70 + 2 * 25, 70 + 2 * 25, 3)  # bbox [60, 50, 130, 150]
    assert crops[1].shape == (150 - 60 + 2 * 25, 60 + 2 * 25, 3)
    corner = dataset2.closeups(pic, _record("7", anns=[_berry(PLUCKABLE, 10, 40, 20)]), pad=25)
    assert corner[1] is None and corner[0].shape == (60 + 25, 30 + 25, 3)  # bbox [10, 10, 30, 60]: clipped at 0
    occ = _berry(UNPLUCKABLE, 190, 90, 60)
    occ["keypoints"][5] = 1  # the top key-point marked occluded
    assert dataset2.occluded_keypoints(_record("7", anns=[_berry(PLUCKABLE, 60, 80, 70), occ])).tolist() == [[220.0, 90.0]]
    assert dataset2.occluded_keypoints(rec).shape == (0, 2)
    h = dataset2.luma_histograms(tmp_path, ["7"], ["low", "high"])
    assert h["high"][255] == 1.0 and h["high"].sum() == 1.0
    luma = cv2.cvtColor(pic, cv2.COLOR_RGB2GRAY)
    assert h["low"][luma[0, 0]] == 0.5 and h["low"][luma[0, -1]] == 0.5


def test_check_dataset2(tmp_path):
    from pathlib import Path

    recs = {f"test/json/{s}.json": json.dumps(_record(s)) for s in ("3", "2")}
    z = _zip(tmp_path, recs)
    out = tmp_path / "ds2"
    cfg = _cfg(z, out, seed=5, illuminations=["normal", "high"])
    index = dataset2.synthesize_dataset2(cfg, progress=False)
    by_stem = {Path(r["file_name"]).stem: r for r in (_record("3"), _record("2"))}
    _, brightness, _ = dataset2.dataset2_summary(index, out_dir=out, machine="m")
    good = {"occluded_keypoints_drawn_visible": 0, "min_occluder_cover": 1.0}
    on_target = {lv: cfg.light[lv].target_luma for lv in ("normal", "high")}
    dataset2.check_dataset2(cfg, index, by_stem, occlusion=good, mean_brightness=on_target)  # passes

    def fails(match, cfg=cfg, index=index, by_stem=by_stem, occlusion=good, mean_brightness=on_target):
        with pytest.raises(AssertionError, match=match):
            dataset2.check_dataset2(cfg, index, by_stem, occlusion=occlusion, mean_brightness=mean_brightness)

    fails(r"4 pictures, not 3 x 2 lights", index={**index, "n_source_images": 3})
    fails("occlusion check", occlusion={**good, "occluded_keypoints_drawn_visible": 1})
    fails("high: mean luma", mean_brightness={**on_target, "high": on_target["high"] * (1.05 + cfg.light["high"].jitter)})
    other = {**by_stem, "3": _record("3", anns=[])}
    fails("annotations differ from the source's", by_stem=other)
    # the published test zip named, no limit: its counts are checked
    fails("not the published test split", cfg=replace(cfg, annotations=str(tmp_path / "test.zip")))
    (out / "json" / "2_high.json").unlink()
    fails("4 PNGs and 3 JSON files for 4 pictures")
