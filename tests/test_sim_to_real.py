"""Real pictures as a training set (issue 20): a real-layout StrawDI root with label masks, trained
on for two iterations (bitmask truth), fine-tuned from a render model, the curve's subsets, the skipped path."""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from _datasets_fixtures import make_strawdi_root
from lab import detection as D
from lab.__main__ import main as lab_main
from lab.config import load_params
from lab.detection import sim_to_real as S
from lab.params import load_config

#: 128 px, a handful of ROIs, narrow heads, 2 iterations at a constant learning rate, no periodic evaluation
TINY = {
    "max_iter": {"sdi": 2}, "iter_factor": {b: 1.0 for b in D.BACKBONES}, "steps": [], "backbone_opts": {},
    "budget_s": {}, "epochs": {}, "min_iter": 1, "patience": 0, "val_max_images": 0,
    "dataset_opts": {"sdi": {"INPUT.MASK_FORMAT": "bitmask"}}, "precision": "fp32", "memory_format": "auto",
    "eval_points": 0, "base_lr": {b: 1e-3 for b in D.BACKBONES},
    "opts": {"INPUT.MIN_SIZE_TRAIN": [96], "INPUT.MAX_SIZE_TRAIN": 128, "INPUT.MIN_SIZE_TEST": 96,
             "INPUT.MAX_SIZE_TEST": 128, "MODEL.RPN.PRE_NMS_TOPK_TRAIN": 128, "MODEL.RPN.POST_NMS_TOPK_TRAIN": 32,
             "MODEL.RPN.PRE_NMS_TOPK_TEST": 64, "MODEL.RPN.POST_NMS_TOPK_TEST": 16,
             "MODEL.ROI_HEADS.BATCH_SIZE_PER_IMAGE": 16, "TEST.DETECTIONS_PER_IMAGE": 8,
             "MODEL.FPN.OUT_CHANNELS": 32, "MODEL.ROI_KEYPOINT_HEAD.CONV_DIMS": [32],
             "MODEL.ROI_MASK_HEAD.NUM_CONV": 1, "MODEL.ROI_MASK_HEAD.CONV_DIM": 32, "MODEL.ROI_BOX_HEAD.NUM_CONV": 1,
             "MODEL.ROI_BOX_HEAD.CONV_DIM": 32, "MODEL.ROI_BOX_HEAD.FC_DIM": 32, "SOLVER.WARMUP_ITERS": 0},
}
PARAMS = load_params("detection")


def _cfg(root: Path, **kw) -> D.DetectionConfig:
    p = copy.deepcopy(PARAMS)
    p.update(backbone="RegNetY-400MF-FPN", dataset="sdi", init="scratch", profile="test", profiles={"test": TINY},
             seed=1, bench_images=1, eval_max_images=0, coco_root=str(root / "coco"),
             models_dir=str(root / "models"), metrics_dir=str(root / "metrics"), **kw)
    return load_config(D.DetectionConfig, p, section="detection")


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    """A StrawDI_Db1 root in the real layout (3 train / 1 val / 1 test pictures, 128 x 96, label PNGs)
    converted by ``lab convert`` and split into ``coco/sdi/<split>.json`` as the conversion stage lays it out."""
    tmp = tmp_path_factory.mktemp("sdi")
    root = make_strawdi_root(tmp / "StrawDI_Db1", per_split={"train": 3, "val": 1, "test": 1}, zipped=(),
                             w=128, h=96)
    one = tmp / "all.json"
    assert lab_main(["convert", "--format", "sdi", "--root", str(root), "--out", str(one), "--absolute"]) == 0
    coco = json.loads(one.read_text())
    (tmp / "coco" / "sdi").mkdir(parents=True)
    for split in ("train", "val", "test"):
        ims = [im for im in coco["images"] if im["split"] == split]
        keep = {im["id"] for im in ims}
        (tmp / "coco" / "sdi" / f"{split}.json").write_text(json.dumps(
            dict(coco, images=ims, annotations=[a for a in coco["annotations"] if a["image_id"] in keep])))
    return tmp


@pytest.fixture(scope="module")
def trained(real):
    """Two iterations on the real train split from scratch (the renders' stand-in for the fine-tuning test)."""
    cfg = _cfg(real)
    return cfg, D.train_and_evaluate(cfg)


def test_two_iterations_on_real_pictures_with_bitmask_truth(real, trained):
    cfg, m = trained
    train = json.loads((real / "coco" / "sdi" / "train.json").read_text())
    assert all(isinstance(a["segmentation"], dict) and "counts" in a["segmentation"] for a in train["annotations"])
    assert not m.get("skipped") and m["dataset"] == "sdi" and m["init"] == "scratch" and m["max_iter"] == 2
    assert m["n_train_images"] == 3 and m["n_eval_images"] == 1
    saved = json.loads(D.metrics_path(cfg).read_text())
    assert saved["box_map50"] == m["box_map50"] and "pluckable" in saved["table3"]["segm"]
    # only the targets' and the robot's models time every compute path
    assert "skipped" in saved["benchmark"] and "step_s" not in saved["benchmark"]
    assert "MASK_FORMAT: bitmask" in (D.model_dir(cfg) / "config.yaml").read_text()


def test_fine_tuning_loads_the_render_weights(real, trained, tmp_path):
    import torch

    cfg, _ = trained
    renders = Path(cfg.models_dir) / "RegNetY-400MF-FPN_dataset2"  # the scratch model stands in for the render one
    shutil.copytree(D.model_dir(cfg), renders, dirs_exist_ok=True)
    ft = dataclasses.replace(cfg, init="dataset2")
    out = tmp_path / "ft"
    train = real / "coco" / "sdi" / "train.json"  # on a curve subset: 2 of the 3 real train pictures
    ids = S.nested_subsets([im["id"] for im in json.loads(train.read_text())["images"]], [2], seed=1)[2]
    sub = S._subset_file(json.loads(train.read_text()), ids, tmp_path / "curve" / "train_2.json", source=train)
    m = D.train_and_evaluate(ft, out_dir=out, metrics_file=tmp_path / "ft.json", train_json=sub,
                             overrides={"SOLVER.BASE_LR": 0.0})
    assert m["init"] == "dataset2" and m["n_train_images"] == 2
    start = torch.load(renders / "model_final.pth", map_location="cpu", weights_only=False)["model"]
    final = torch.load(out / "model_final.pth", map_location="cpu", weights_only=False)["model"]
    # learning rate 0: the fine-tuned weights are the render model's, tensor for tensor
    assert start.keys() == final.keys() and all(torch.equal(start[k], final[k]) for k in start)
    assert str(renders / "model_final.pth") in (out / "config.yaml").read_text()


def test_a_changed_head_shape_is_an_error_naming_the_file_and_tensor(real, trained, tmp_path):
    cfg, _ = trained
    renders = Path(cfg.models_dir) / "RegNetY-400MF-FPN_dataset2"
    shutil.copytree(D.model_dir(cfg), renders, dirs_exist_ok=True)
    ft = dataclasses.replace(cfg, init="dataset2")
    with pytest.raises(ValueError, match=r"RegNetY-400MF-FPN_dataset2/model_final\.pth: tensor "
                                         r"'roi_heads\.box_predictor\.cls_score\.weight' has shape"):
        D.train_and_evaluate(ft, out_dir=tmp_path / "bad", metrics_file=tmp_path / "bad.json",
                             overrides={"MODEL.ROI_HEADS.NUM_CLASSES": 3})
    with pytest.raises(FileNotFoundError, match="X101_dataset2/model_final.pth"):
        D.train_and_evaluate(dataclasses.replace(ft, backbone="X101"), out_dir=tmp_path / "x",
                             metrics_file=tmp_path / "x.json")
    with pytest.raises(ValueError, match="init must be scratch or one of dataset1, dataset2"):
        dataclasses.replace(cfg, init="sdi")


def test_curve_subsets_are_seeded_and_nested():
    ids = list(range(1, 301))
    a, b = S.nested_subsets(ids, [10, 30, 100], seed=2022), S.nested_subsets(ids[::-1], [10, 30, 100], seed=2022)
    assert a == b  # the order the ids come in does not matter, the seed does
    assert set(a[10]) < set(a[30]) < set(a[100]) and [len(a[n]) for n in (10, 30, 100)] == [10, 30, 100]
    assert S.nested_subsets(ids, [10], seed=2023)[10] != a[10]
    assert S.curve_points(100, [10, 30, 100]) == ["10", "30", "all"] and S.curve_points(300, [10]) == ["10", "all"]


def test_curve_entry_reads_the_six_scores():
    scores = {"box_map50": 40.0, "table3": {"segm": {"pluckable": {"AP50": 30.0}}, "keypoints": {"pluckable": {"AP50": 20.0}}},
              "p2": {"all": {"pluckable_precision": 0.5, "pluckable_recall": float("nan")}},
              "picking": {"pluckable": {"pick_err_px_median": 7.0}}}
    assert S.curve_entry(scores) == {"box_map50": 40.0, "segm.pluckable.AP50": 30.0, "keypoints.pluckable.AP50": 20.0,
                                     "p2.precision": None, "p2.recall": None, "p2.threshold": None,
                                     "p2.precision@0.5": 0.5, "p2.recall@0.5": None, "picking.median_px": 7.0}
    # P2's precision / recall at the val-chosen threshold, beside the fixed 0.5
    op = S.curve_entry({**scores, "p2_operating": {"threshold": 0.3, "precision": 0.8, "recall": 0.7}})
    assert (op["p2.threshold"], op["p2.precision"], op["p2.recall"]) == (0.3, 0.8, 0.7)


def test_without_pictures_everything_real_is_skipped(tmp_path):
    (tmp_path / "coco" / "sdi").mkdir(parents=True)
    # the published test annotations (data/raw, tracked; no pictures), converted as the stage does
    one = tmp_path / "published.json"
    raw = Path(__file__).parents[1] / "data" / "raw" / "sdi_keypoints"
    assert lab_main(["convert", "--format", "sdi", "--root", str(raw), "--out", str(one)]) == 0
    published = json.loads(one.read_text())
    published = dict(published, images=[im for im in published["images"] if im.get("split", "test") == "test"])
    for split in ("train", "val"):
        (tmp_path / "coco" / "sdi" / f"{split}.json").write_text(json.dumps(dict(published, images=[], annotations=[])))
    (tmp_path / "coco" / "sdi" / "test.json").write_text(json.dumps(published))  # annotations, no pictures
    cfg = _cfg(tmp_path)
    m = D.train_and_evaluate(cfg)
    saved = json.loads(D.metrics_path(cfg).read_text())
    assert m == saved and saved["skipped"] is True and "no training pictures" in saved["reason"]
    assert "convert.sdi_root" in saved["how_to_enable"] and (D.model_dir(cfg) / "skipped.json").is_file()
    # the summary reads only the models the detection stages declare, and leaves a skipped one out
    for name in [*cfg.models, *cfg.chain]:
        (Path(cfg.metrics_dir) / f"03_detectron2_{name}.json").write_text(json.dumps(saved))
    assert D.collect_models(cfg) == []
    s2r = load_config(S.SimToRealStageConfig, {**load_params("sim2real"), "coco_root": str(tmp_path / "coco"),
                                               "results_dir": str(tmp_path / "s2r")}, section="sim2real")
    curve = S.data_efficiency(s2r, cfg)
    assert curve["skipped"] is True and "convert.sdi_root" in curve["how_to_enable"]
    # the cpu profile's real-picture schedule: 8 epochs at 2 pictures a step, at least 60 iterations
    cpu = load_config(D.DetectionConfig, None, section="detection")
    assert S.curve_iterations(cpu, backbone="R50-FPN", dataset="sdi", sizes={"10": 10, "30": 30, "all": 100}) == {
        "10": 60, "30": 120, "all": 400}
    stats = S.real_photo_statistics(s2r, split="test")
    assert stats["measured"] is False and "recorded figures" in stats["source"]
    assert "not measured here" in S.realism_text(curve)


def test_curve_trains_each_start_on_the_nested_subsets_for_its_iterations(real, monkeypatch, tmp_path):
    """data_efficiency's plumbing with the trainings stubbed (each returns its own N as box mAP): which
    subsets, iterations and starts it trains, the reused fine-tuned model at N = all, the six scores."""
    from lab.detection import offline

    calls = []

    def fake_train(dc, *, train_json=None, eval_json=None, out_dir=None, metrics_file=None, benchmark=None,
                   timing=True, overrides=None):
        ids = [im["id"] for im in json.loads(Path(train_json).read_text())["images"]]
        its = D.schedule(dc.profiles[dc.profile], backbone=dc.backbone, dataset=dc.dataset, n_train=len(ids),
                         ims_per_batch=2)["max_iter"]
        calls.append((dc.init, ids, its, benchmark or timing))
        return {"box_map50": float(len(ids) if len(ids) < 3 else 99)}

    monkeypatch.setattr(S, "train_and_evaluate", fake_train)
    monkeypatch.setattr(offline, "evaluate_model", lambda *a, **k: ({"scores": {"box_map50": 5.0}}, []))
    s2r = load_config(S.SimToRealStageConfig, {
        **load_params("sim2real"), "coco_root": str(real / "coco"), "results_dir": str(tmp_path / "s2r"),
        "curve": {"backbones": ["RegNetY-400MF-FPN"], "sizes": [1, 2], "seed": 3, "eval_split": "test",
                  "eval_max_images": 0},
        "models": {"RegNetY-400MF-FPN_sdi": {"backbone": "RegNetY-400MF-FPN", "dataset": "sdi", "init": "dataset2"}}},
        section="sim2real")
    trained = {"RegNetY-400MF-FPN_sdi": {"box_map50": 77.0, "eval_coco": str(real / "coco" / "sdi" / "test.json")}}
    dc = _cfg(real)  # 4 epochs at 2 pictures a step, at least 2 iterations: N = 1, 2, 3 -> 2, 4, 6
    dc = dataclasses.replace(dc, profiles={"test": dataclasses.replace(dc.profiles["test"], epochs={"sdi": 4},
                                                                      min_iter=2)})
    curve = S.data_efficiency(s2r, dc, trained=trained)
    per = curve["models"]["RegNetY-400MF-FPN"]
    assert curve["skipped"] is False and curve["n_train_images"] == 3
    assert set(curve["subsets"]["1"]) < set(curve["subsets"]["2"])
    assert per["renders_only"]["0"]["box_map50"] == 5.0
    assert {n: v["box_map50"] for n, v in per["scratch"].items()} == {"1": 1.0, "2": 2.0, "all": 99.0}
    assert {n: v["box_map50"] for n, v in per["from_renders"].items()} == {"1": 1.0, "2": 2.0, "all": 77.0}
    assert [(init, its) for init, _, its, _ in calls] == [("scratch", 2), ("scratch", 4), ("scratch", 6),
                                                          ("dataset2", 2), ("dataset2", 4)]
    assert curve["iterations"]["RegNetY-400MF-FPN"] == {"1": 2, "2": 4, "all": 6}
    assert calls[0][1] == curve["subsets"]["1"] and calls[3][1] == curve["subsets"]["1"] and len(calls[2][1]) == 3
    assert not any(b for *_, b in calls)  # the curve's trainings are neither benchmarked nor timed
    assert list(S.curve_table(curve).columns) == list(S.CURVE_METRICS)
    assert S.transfer_table(curve)["box_map50"].tolist() == [5.0, 77.0, 99.0]
    assert "N = 1: -4.0, N = 2: -3.0, N = all: +72.0" in S.realism_text(curve)


def test_domain_gap_uses_the_statistics_it_is_given(tmp_path):
    """The domain-gap table compares the renders with whatever real statistics come in (measured from
    the root when it holds pictures), not with the recorded figures."""
    from lab.synth.dataset2 import REAL_STRAWDI_PHOTOS

    pooled = {"luma": 100.0, "saturation": 50.0, "laplacian_var": 1000.0, "n_pictures": 2,
              "berry_rgb": {"pluckable": [200.0, 100.0, 70.0], "unpluckable": [180.0, 170.0, 70.0]}}
    (tmp_path / "m.json").write_text(json.dumps({"domain_gap": {"reference": REAL_STRAWDI_PHOTOS, "normal": pooled}}))
    measured = dict(pooled, luma=200.0, source="measured now")
    table = S.domain_gap(tmp_path / "m.json", measured)
    assert table.loc["mean luma", "real photos"] == "200" and table.loc["mean luma", "gap (normal)"] == "-50.0 %"


def test_stage06_end_to_end_on_a_converted_real_root(tmp_path, monkeypatch):
    """A real-layout root (1008 x 756, label PNGs, COCO ids from 1) converted by the lab's own conversion,
    the renders laid out from its test split: the evaluation drops those pictures (falling back to val),
    the real photo statistics read the converted ids, every stage-06 table builds, and a rerun of the
    curve reuses its cached points."""
    import zipfile

    from lab import conversion as cv
    from lab.detection import offline
    from lab.synth.dataset2 import REAL_STRAWDI_PHOTOS

    root = make_strawdi_root(tmp_path / "StrawDI_Db1", per_split={"train": 2, "val": 1, "test": 2}, zipped=("test",),
                             w=1008, h=756)
    cv.convert_sources({"sdi": {"format": "sdi-root", "root": str(root)}}, out_dir=tmp_path / "coco",
                       fractions={"train": 1}, seed=0, margin=1.0, skip_bad=False, label_min_iou=0.3)
    val = json.loads((tmp_path / "coco" / "sdi" / "val.json").read_text())
    assert {c["id"] for c in val["categories"]} == {1, 2} and {a["category_id"] for a in val["annotations"]} == {1, 2}
    layouts = root / "test.zip"  # the renders' synth2.annotations: StrawDI's test JSONs
    dcfg = dataclasses.replace(load_config(D.DetectionConfig, None, section="detection"),
                               coco_root=str(tmp_path / "coco"), models_dir=str(tmp_path / "models"),
                               metrics_dir=str(tmp_path / "metrics"), eval_max_images=0)
    s2r = load_config(S.SimToRealStageConfig, {
        **load_params("sim2real"), "coco_root": str(tmp_path / "coco"), "results_dir": str(tmp_path / "s2r"),
        "backbones": ["R50-FPN"], "max_images": 0, "renders_metrics": str(tmp_path / "renders.json"),
        "curve": {"backbones": ["R50-FPN"], "sizes": [1], "seed": 3, "eval_split": "test", "eval_max_images": 0},
        "models": {"R50-FPN_sdi": {"backbone": "R50-FPN", "dataset": "sdi", "init": "dataset2"}}}, section="sim2real")

    # the test split is all render layouts: the next split (val) is scored, nothing dropped from it
    u = offline.unseen_split(s2r, render_annotations=layouts, splits=["test", "val"])
    assert (u["split"], u["n_dropped_overlap"], u["tried"]) == ("val", 0, {"test": 2})
    assert u["coco"] == str(tmp_path / "coco" / "sdi" / "val.json")
    # renders laid out from one of the two test pictures: that one dropped, a filtered file written
    part = tmp_path / "one.zip"
    with zipfile.ZipFile(layouts) as src, zipfile.ZipFile(part, "w") as dst:
        dst.writestr("test/json/4.json", src.read("test/json/4.json"))
    u = offline.unseen_split(s2r, render_annotations=part, splits=["test"])
    assert (u["split"], u["n_images"], u["n_dropped_overlap"]) == ("test", 1, 1) and u["dropped"][0].endswith("test/img/4.png")
    kept = json.loads(Path(u["coco"]).read_text())
    assert Path(u["coco"]).parent == tmp_path / "s2r" / "eval" and len(kept["images"]) == 1
    assert kept["images"][0]["file_name"].endswith("test/img/5.png") and Path(kept["images"][0]["file_name"]).is_file()
    assert {a["image_id"] for a in kept["annotations"]} == {kept["images"][0]["id"]}

    # the render models' scoring stubbed: "predictions" = the truth itself, scored 0.9 and 0.4
    def fake_evaluate(model_dir, coco_json, *, cfg, max_images=0, progress=True, image_root=None):
        coco = json.loads(Path(coco_json).read_text())
        res = [{"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                "segmentation": a["segmentation"], "keypoints": a["keypoints"], "score": 0.9 if k % 3 == 0 else 0.4}
               for k, a in enumerate(coco["annotations"])]
        return {"scores": {"box_map50": 50.0, "coco": {"bbox": {"AP": 30.0}}}, "n_eval_images": len(coco["images"]),
                "infer_ms_per_image": 1.0}, res

    monkeypatch.setattr(offline, "evaluate_model", fake_evaluate)
    m = offline.sim_to_real(s2r, dcfg, render_annotations=layouts, progress=False)
    assert not m["skipped"] and (m["split"], m["n_dropped_overlap"], m["dropped"]) == ("val", 0, [])
    op = m["models"]["R50-FPN"]["operating"]
    assert op["val_threshold"]["threshold"] is None and "no val pictures" in op["val_threshold"]["reason"]
    assert (op["at_0.5"]["precision"], op["at_0.5"]["recall"]) == (1.0, 0.5)  # the pluckable berry at 0.4 left out
    assert offline.gap_table(m).loc[("R50-FPN", "box AP"), "real"] == 30.0
    assert list(offline.operating_table(m).columns) == ["threshold", "precision", "recall", "f1"]

    stats = S.real_photo_statistics(s2r, split=m["split"])  # converted ids from 1: no IndexError
    assert stats["measured"] and stats["n_pictures"] == 1 and stats["berry_rgb"]["pluckable"] is not None

    calls = []

    def fake_train(dc, *, train_json=None, eval_json=None, out_dir=None, metrics_file=None, benchmark=None,
                   timing=True, overrides=None):
        calls.append((dc.init, Path(eval_json).stem))
        return {"box_map50": float(dc.profiles[dc.profile].min_iter)}

    monkeypatch.setattr(S, "train_and_evaluate", fake_train)
    curve = S.data_efficiency(s2r, dcfg, render_annotations=layouts)
    assert (curve["eval_split"], curve["n_dropped_overlap"], curve["cached"]) == ("val", 0, [])
    assert len(calls) == 4 and {e for _, e in calls} == {"val"}
    again = S.data_efficiency(s2r, dcfg, render_annotations=layouts)  # nothing changed: every point reused
    assert len(calls) == 4 and sorted(again["cached"]) == sorted(f"R50-FPN_{s}_{n}" for s in ("scratch", "from_renders")
                                                                 for n in ("1", "all"))
    assert again["models"] == curve["models"]
    prof = dcfg.profiles[dcfg.profile]
    changed = dataclasses.replace(dcfg, profiles={**dcfg.profiles, dcfg.profile: dataclasses.replace(prof, min_iter=61)})
    S.data_efficiency(s2r, changed, render_annotations=layouts)  # another schedule: every point trains again
    assert len(calls) == 8

    (tmp_path / "renders.json").write_text(json.dumps({"domain_gap": {"reference": REAL_STRAWDI_PHOTOS, "normal": stats}}))
    assert "mean luma" in S.domain_gap(s2r.renders_metrics, stats).index
    assert len(S.curve_table(curve)) == 5 and len(S.transfer_table(curve)) == 3
    assert "N = 1" in S.realism_text(curve) and len(S.sdi_table3([]))
