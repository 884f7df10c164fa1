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
