"""lab.detection: configs, the three backbones train, evaluation, the stage runner, the CLI."""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _tiny_coco import make_tiny_coco  # noqa: E402

from lab import detection as D  # noqa: E402
from lab.camera import CameraModel  # noqa: E402
from lab.config import load_params  # noqa: E402
from lab.params import ConfigError, load_config  # noqa: E402

#: the test profile: 128 px, a handful of ROIs, a two-key-point-conv head, 2 iterations
TINY = {
    "max_iter": {"tiny": 2},
    "iter_factor": {"R50-FPN": 1.0, "X101": 1.0, "X101-FPN": 1.0, "RegNetY-400MF-FPN": 1.0},
    "steps": [],
    "backbone_opts": {},
    "dataset_opts": {},
    "precision": "auto",
    "memory_format": "auto",
    "budget_s": {},
    "epochs": {},
    "min_iter": 1,
    "eval_points": 1,
    "patience": 0,
    "val_max_images": 0,
    "base_lr": {"R50-FPN": 1e-3, "X101": 2.5e-4, "X101-FPN": 2.5e-4, "RegNetY-400MF-FPN": 1e-3},
    "opts": {
        "INPUT.MIN_SIZE_TRAIN": [128], "INPUT.MAX_SIZE_TRAIN": 160,
        "INPUT.MIN_SIZE_TEST": 128, "INPUT.MAX_SIZE_TEST": 160,
        "MODEL.RPN.PRE_NMS_TOPK_TRAIN": 256, "MODEL.RPN.POST_NMS_TOPK_TRAIN": 64,
        "MODEL.RPN.PRE_NMS_TOPK_TEST": 128, "MODEL.RPN.POST_NMS_TOPK_TEST": 16,
        "MODEL.ROI_HEADS.BATCH_SIZE_PER_IMAGE": 16, "TEST.DETECTIONS_PER_IMAGE": 8,
        "MODEL.ROI_KEYPOINT_HEAD.CONV_DIMS": [32, 32],
        "MODEL.ROI_MASK_HEAD.NUM_CONV": 1, "MODEL.ROI_MASK_HEAD.CONV_DIM": 32,
        "MODEL.ROI_BOX_HEAD.NUM_CONV": 1, "MODEL.ROI_BOX_HEAD.CONV_DIM": 32, "MODEL.ROI_BOX_HEAD.FC_DIM": 64,
        "MODEL.ROI_BOX_HEAD.POOLER_SAMPLING_RATIO": 2, "MODEL.ROI_MASK_HEAD.POOLER_SAMPLING_RATIO": 2,
        "MODEL.ROI_KEYPOINT_HEAD.POOLER_SAMPLING_RATIO": 2, "SOLVER.WARMUP_ITERS": 1,
    },
}

#: params.yaml's detection section: every model config below is built from it
PARAMS = load_params("detection")
def _load(params):
    return load_config(D.DetectionConfig, params, section="detection")


CFG = _load(PARAMS)


def _tiny_cfg(root: Path) -> D.DetectionConfig:
    """params.yaml's section with the tiny profile and the tiny set under ``root``."""
    p = copy.deepcopy(PARAMS)
    p.update(backbone="R50-FPN", dataset="tiny", profile="test", profiles={"test": TINY}, seed=1, bench_images=1,
             eval_max_images=0, coco_root=str(root / "coco"), models_dir=str(root / "models"),
             metrics_dir=str(root / "metrics"), benchmark={**PARAMS["benchmark"], "steps": 1, "warmup": 0},
             targets={**PARAMS["targets"], "model": "R50-FPN_tiny"})  # the targets' model: its step is benchmarked
    return _load(p)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny")
    js = make_tiny_coco(root / "imgs")
    for split in ("train", "val", "test"):
        (root / "coco" / "tiny").mkdir(parents=True, exist_ok=True)
        (root / "coco" / "tiny" / f"{split}.json").write_text(js.read_text())
    # as the conversion stage writes it: registered through lab.datasets.register_datasets
    (root / "coco" / "tiny" / "meta.json").write_text("{}")
    return root


@pytest.fixture(scope="module")
def trained(tiny):
    """The foundation smoke test through the stage runner: R50-FPN Mask R-CNN + 5 key-points,
    two training steps, inference + COCOEvaluator(use_fast_impl=False) on CPU images."""
    cfg = _tiny_cfg(tiny)
    metrics = D.train_and_evaluate(cfg)
    return D.model_dir(cfg), metrics


def _coco(js):
    return D.load_coco(js)


# --------------------------------------------------------------------------- configs
def test_every_config_file_loads_on_its_zoo_base():
    from detectron2 import model_zoo
    from detectron2.config import get_cfg

    files = sorted(p.name for p in D.CONFIG_DIR.glob("*.yaml"))
    assert set(files) == {D.BASE_CONFIG} | {f for _, f in D.BACKBONES.values()}
    for zoo, lab_file in D.BACKBONES.values():
        cfg = get_cfg()
        D.add_strawberry_config(cfg)
        cfg.merge_from_file(model_zoo.get_config_file(zoo))
        cfg.merge_from_file(str(D.CONFIG_DIR / D.BASE_CONFIG))
        cfg.merge_from_file(str(D.CONFIG_DIR / lab_file))
        assert cfg.MODEL.RESNETS.NORM == "GN"


@pytest.mark.parametrize("backbone", list(D.BACKBONES))
def test_build_config_schema_and_scratch(backbone):
    cfg = D.build_config(backbone, CFG, dataset="dataset1")
    assert cfg.MODEL.ROI_HEADS.NUM_CLASSES == 2 and cfg.MODEL.ROI_KEYPOINT_HEAD.NUM_KEYPOINTS == 5
    assert len(cfg.TEST.KEYPOINT_OKS_SIGMAS) == 5 and cfg.MODEL.WEIGHTS == ""
    assert cfg.MODEL.MASK_ON and cfg.MODEL.KEYPOINT_ON and cfg.MODEL.RESNETS.NORM == "GN"
    assert cfg.DATASETS.TRAIN == ("strawberry_dataset1_train",)
    if backbone.startswith("X101"):
        assert (cfg.MODEL.RESNETS.DEPTH, cfg.MODEL.RESNETS.NUM_GROUPS, cfg.MODEL.RESNETS.WIDTH_PER_GROUP) == (101, 32, 8)
        assert not cfg.MODEL.RESNETS.STRIDE_IN_1X1
    assert ("fpn" in cfg.MODEL.BACKBONE.NAME) == backbone.endswith("FPN")
    assert cfg.is_frozen()
    # the lab keys come from params.yaml, not from code defaults
    assert cfg.STRAWBERRY.BRIGHTNESS == tuple(PARAMS["augment"]["brightness"])
    assert cfg.STRAWBERRY.KEYPOINT_VISIBLE_THRESH == PARAMS["picking"]["keypoint_visible_thresh"]
    assert cfg.STRAWBERRY.DEPTH_HALF_WINDOW == PARAMS["picking"]["depth_half_window_px"]
    assert cfg.SEED == PARAMS["seed"] and cfg.STRAWBERRY.PROFILE == PARAMS["profile"]


def test_unknown_backbone():
    with pytest.raises(ValueError, match="unknown backbone"):
        D.build_config("R18", CFG, dataset=None)


@pytest.mark.parametrize("profile", ["cpu", "paper"])
def test_params_profiles_build(profile):
    prof = PARAMS["profiles"][profile]
    cfg_p = _load({**PARAMS, "profile": profile})
    for bb in D.BACKBONES:
        for ds in D.DATASETS:
            cfg = D.build_config(bb, cfg_p, dataset=ds)
            if ds in prof["budget_s"] or ds in prof["epochs"]:  # the runner sets it from the step / the pictures
                assert cfg.SOLVER.MAX_ITER == prof["min_iter"]
            else:
                assert cfg.SOLVER.MAX_ITER == round(prof["max_iter"][ds] * prof["iter_factor"][bb])
            assert cfg.STRAWBERRY.PROFILE == profile
    # the real StrawDI pictures: label-mask RLE truth read as bitmasks
    assert D.build_config("R50-FPN", cfg_p, dataset="sdi").INPUT.MASK_FORMAT == "bitmask"
    if profile == "cpu":  # the stated CPU input size of the real 1008 x 756 pictures: 533 x 400
        assert D.build_config("R50-FPN", cfg_p, dataset="sdi").INPUT.MIN_SIZE_TRAIN == (400,)
    if profile == "paper":  # P1's Dataset-2 is the real StrawDI: its 20,000 iterations
        assert prof["max_iter"] == {"dataset1": 2200, "dataset2": 20000, "sdi": 20000}
        cfg = D.build_config("R50-FPN", cfg_p, dataset="dataset1")
        assert cfg.MODEL.ROI_KEYPOINT_HEAD.CONV_DIMS == (512,) * 8  # full head


def test_config_schema_names_missing_unknown_and_mistyped_keys():
    p = copy.deepcopy(PARAMS)
    del p["match_iou"]
    with pytest.raises(ConfigError, match="missing key 'match_iou'"):
        _load(p)
    with pytest.raises(ConfigError, match="unknown key 'scor_thresh'"):
        _load({**PARAMS, "scor_thresh": 0.5})
    p = copy.deepcopy(PARAMS)
    del p["profiles"]["cpu"]["budget_s"]
    with pytest.raises(ConfigError, match="budget_s"):
        _load(p)
    with pytest.raises(ConfigError, match="num_processes"):
        _load({**PARAMS, "num_processes": "two"})
    with pytest.raises(ConfigError, match="detection'.*profile 'gpu'"):
        _load({**PARAMS, "profile": "gpu"})
    with pytest.raises(ConfigError, match="part must be"):
        _load({**PARAMS, "part": "both"})


def test_profiles_are_separate_params_keys():
    """DVC tracks detection.profiles.cpu and detection.profiles.paper as separate keys: a stage
    reads only its own profile, so editing ``paper`` leaves a cpu model's config unchanged."""
    cpu = D.build_config("R50-FPN", CFG, dataset="dataset1").dump()
    p = copy.deepcopy(PARAMS)
    p["profiles"]["paper"]["max_iter"]["dataset1"] = 1
    p["profiles"]["paper"]["opts"]["SOLVER.IMS_PER_BATCH"] = 64
    assert D.build_config("R50-FPN", _load(p), dataset="dataset1").dump() == cpu


# --------------------------------------------------------------------------- evaluation
def _gt_as_results(coco):
    res = []
    for a in coco.dataset["annotations"]:
        res.append({"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"],
                    "segmentation": a["segmentation"], "keypoints": list(a["keypoints"]), "score": 1.0})
    return res


def test_table3_ground_truth_is_100_jitter_lower(tiny):
    coco = _coco(tiny / "coco" / "tiny" / "test.json")
    res = _gt_as_results(coco)
    t = D.table3_metrics(coco, res, iou_thrs=CFG.iou_thrs, kpt_sigmas_avg=CFG.kpt_sigmas_avg)
    for task in ("segm", "keypoints"):
        for cls in ("pluckable", "unpluckable"):
            assert t[task][cls] == {"AP50": 100.0, "AP70": 100.0, "AP90": 100.0}
    rng = np.random.default_rng(0)
    jit = copy.deepcopy(res)
    for r in jit:
        k = np.asarray(r["keypoints"]).reshape(-1, 3)
        k[:, :2] += rng.normal(0, 4.0, size=(5, 2))
        r["keypoints"] = k.ravel().tolist()
    tj = D.table3_metrics(coco, jit, iou_thrs=CFG.iou_thrs, kpt_sigmas_avg=CFG.kpt_sigmas_avg)
    assert tj["segm"] == t["segm"]
    assert tj["keypoints"]["pluckable"]["AP90"] < 100
    assert tj["keypoints"]["pluckable"]["AP90"] <= tj["keypoints"]["pluckable"]["AP50"]
    empty = D.table3_metrics(coco, [], iou_thrs=CFG.iou_thrs, kpt_sigmas_avg=CFG.kpt_sigmas_avg)
    assert empty["keypoints"]["pluckable"]["AP50"] == 0.0


def test_detector_view_and_illumination(tiny):
    coco = _coco(tiny / "coco" / "tiny" / "test.json")
    res = _gt_as_results(coco)
    m = D.detector_metrics(coco, res, score_thresh=0.5, match_iou=0.5)
    assert m["all"]["pluckable_precision"] == 1.0 and m["all"]["pluckable_recall"] == 1.0
    assert m["all"]["map50"] == pytest.approx(100.0)
    assert set(m["illumination"]) == {"normal", "low", "high"}
    low = [r for r in res if r["image_id"] != 2]  # drop the "low" image's predictions
    m2 = D.detector_metrics(coco, low, score_thresh=0.5, match_iou=0.5)
    assert m2["illumination"]["low"]["pluckable_recall"] == 0.0
    assert m2["illumination"]["normal"]["pluckable_recall"] == 1.0


def test_picking_errors_zero_for_truth_and_known_shift(tiny):
    coco = _coco(tiny / "coco" / "tiny" / "test.json")
    res = _gt_as_results(coco)
    rule = {"half_window": 2, "margin_ratio": 0.5, "quantiles": (0.25, 0.75), "axis_offset_ratio": 0.3}
    s = D.picking_errors(coco, res, match_iou=0.5, **rule)["summary"]
    assert s["all"]["n"] == 6 and s["all"]["pick_err_px_median"] == 0.0 and s["all"]["orient_err_deg_median"] == 0.0
    for r in res:
        r["keypoints"][0] += 3.0
        r["keypoints"][1] += 4.0
    depth = np.full((128, 128), 500, np.uint16)
    cam = CameraModel(K=np.array([[500.0, 0, 64], [0, 500.0, 64], [0, 0, 1]]), dist=np.zeros(5), image_size=(128, 128))
    s = D.picking_errors(coco, res, match_iou=0.5, **rule, depth_lookup=lambda im: (depth, cam))["summary"]
    assert s["pluckable"]["pick_err_px_median"] == pytest.approx(5.0)
    assert s["visible"]["pick_err_mm_median"] == pytest.approx(5.0)  # 5 px at 0.5 m, f = 500 px


# --------------------------------------------------------------------------- training
def test_stage_runner_trains_evaluates_and_writes(trained, tiny):
    out, m = trained
    for name in ("model_final.pth", "config.yaml", "metrics.json", "loss_history.json", "losses.csv"):
        assert (out / name).is_file(), name
    assert (out / "inference" / "coco_instances_results.json").is_file()
    saved = json.loads(D.metrics_path(_tiny_cfg(tiny)).read_text())
    assert saved["backbone"] == "R50-FPN" and saved["max_iter"] == 2
    assert set(saved["table3"]) == {"segm", "keypoints"}
    assert saved["benchmark"]["train_s_per_iter"] > 0 and saved["benchmark"]["infer_ms_per_image"] > 0
    b = saved["benchmark"]
    # every compute path forced side by side, and the one this machine resolved to
    assert set(b["step_s"]) == {"baseline", "this profile", *D.FORCED_PATHS} and b["speedup_vs_fp32"] > 0
    assert b["path"] in D.FORCED_PATHS and b["step_s"]["this profile"] == b["step_s"][b["path"]]
    assert b["faster_path"] == min(D.FORCED_PATHS, key=lambda k: b["step_s"][k]) and b["isa"] == D.cpu_isa()
    assert {"trunk", "FPN", "RPN", "backward (+ bookkeeping)", "data loading", "optimizer step", "step"} <= set(
        b["components"]["this profile"])
    comp = b["components"]["this profile"]  # the parts of the trainer's own step add up to the step
    assert comp["data loading"] + comp["optimizer step"] + comp["backward (+ bookkeeping)"] + comp[
        "whole model (forward + losses)"] == pytest.approx(comp["step"])
    # the learning curve: the val split evaluated once, at the end (eval_points 1), with its training time
    assert [r["iteration"] for r in saved["learning_curve"]] == [2] and "bbox/AP50" in saved["learning_curve"][0]
    assert saved["learning_curve"][0]["train_s"] == pytest.approx(2 * b["train_s_per_iter"])
    assert saved["schedule"]["source"] == "iterations" and saved["schedule"]["iterations_trained"] == 2
    assert saved["schedule"]["kept"] in ("best", "last") and saved["val"]["source"] == "val split"
    # the operating point: chosen on val, applied to the eval split; p2 stays at score_thresh
    op = json.loads((out / "operating_point.json").read_text())
    assert saved["operating_point"] == op and saved["p2_operating"]["threshold"] == op["threshold"]
    # the robot's: the val-chosen threshold, else detection.score_thresh, saying which
    assert op["robot_threshold"] == (op["threshold"] if op["threshold"] is not None else PARAMS["score_thresh"])
    assert op["robot_threshold_source"].startswith("val" if op["threshold"] is not None else "detection.score_thresh")
    assert "pluckable" in saved["coco_sigmas"]["keypoints"] and saved["camera"]["width"] == 128
    assert {"pick_err_px_rms", "box_centre_err_px_median"} <= set(saved["picking"]["all"])
    hist = json.loads((out / "loss_history.json").read_text())
    assert [it for it, _ in hist["total_loss"]] == [0, 1]
    assert np.isfinite(m["final_total_loss"])


@pytest.mark.slow
@pytest.mark.parametrize("backbone", ["X101", "X101-FPN"])
def test_backbone_trains_two_iterations(backbone, tiny, tmp_path):
    from detectron2.data import MetadataCatalog

    js = tiny / "coco" / "tiny" / "train.json"
    from lab.datasets import register_coco_split

    name = register_coco_split("tiny_slow_train", js, "/")
    assert MetadataCatalog.get(name).keypoint_flip_map == [("left_grasp", "right_grasp")]
    cfg = D.build_config(backbone, _tiny_cfg(tiny), dataset=None, overrides={"DATASETS.TRAIN": (name,)},
                         output_dir=tmp_path)
    D.train(cfg, registrations=[(name, str(js), "/")], num_processes=1)
    hist = json.loads((tmp_path / "loss_history.json").read_text())
    assert len(hist["total_loss"]) == 2 and all(np.isfinite(v) for _, v in hist["total_loss"])
    assert "loss_keypoint" in hist and "loss_mask" in hist


# --------------------------------------------------------------------------- inference + CLI
def test_predict_instances(trained, tiny):
    predictor = D.load_predictor(trained[0])
    rgb = D.read_rgb(tiny / "imgs" / "0000_normal.png")
    depth = np.full(rgb.shape[:2], 400, np.uint16)
    inst = D.predict_instances(predictor, rgb, depth=depth, K=np.eye(3) * [100, 100, 1])
    cam = CameraModel(K=np.eye(3) * [100, 100, 1], dist=np.zeros(5), image_size=(128, 128))
    assert D.predict_instances(predictor, rgb, depth=depth, camera=cam) == inst  # K: the same pinhole
    assert predictor.cfg.STRAWBERRY.KEYPOINT_VISIBLE_THRESH == PARAMS["picking"]["keypoint_visible_thresh"]
    for i in inst:
        assert i["class"] in ("pluckable", "unpluckable") and 0 <= i["score"] <= 1
        assert set(i["keypoints"]) == {"picking_point", "top", "bottom", "left_grasp", "right_grasp"}
        assert len(i["picking_px"]) == 2 and isinstance(i["picking_visible"], bool)
    overlay = D.draw_predictions(rgb, inst, kpt_thresh=0.0)
    assert overlay.shape == rgb.shape and overlay.dtype == np.uint8
    assert (not inst) or (overlay != rgb).any()
    with pytest.raises(ValueError, match="depth size"):
        D.predict_instances(predictor, rgb, depth=np.zeros((10, 10), np.uint16), K=np.eye(3))


def _cli(argv):
    from lab.__main__ import main

    return main(["detect", *argv])


def test_cli_writes_result_and_overlay(trained, tiny, tmp_path):
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps({"K": [[100, 0, 64], [0, 100, 64], [0, 0, 1]], "dist": [0, 0, 0, 0, 0], "image_size": [128, 128]}))
    depth = tmp_path / "d.npy"
    np.save(depth, np.full((128, 128), 400, np.uint16))
    out, ov = tmp_path / "r.json", tmp_path / "o.png"
    rc = _cli(["--model", str(trained[0]), "--rgb", str(tiny / "imgs" / "0001_low.png"), "--depth", str(depth),
               "--camera", str(cam), "--out", str(out), "--overlay", str(ov)])
    assert rc == 0
    res = json.loads(out.read_text())
    assert res["image_size"] == [128, 128] and isinstance(res["instances"], list)
    assert ov.stat().st_size > 0


def test_cli_errors_write_nothing(trained, tiny, tmp_path, capsys):
    img = str(tiny / "imgs" / "0000_normal.png")
    out = tmp_path / "r.json"
    bad_dir = tmp_path / "broken"
    bad_dir.mkdir()
    (bad_dir / "config.yaml").write_text((trained[0] / "config.yaml").read_text())
    (bad_dir / "model_final.pth").write_bytes(b"not a checkpoint")
    not_img = tmp_path / "x.png"
    not_img.write_text("text")
    depth = tmp_path / "d.npy"
    np.save(depth, np.zeros((50, 60), np.uint16))
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps({"K": np.eye(3).tolist(), "dist": [0] * 5, "image_size": [128, 128]}))
    good_depth = tmp_path / "d128.npy"
    np.save(good_depth, np.full((128, 128), 400, np.uint16))
    wrong_cam = tmp_path / "p2_camera.json"
    wrong_cam.write_text(json.dumps({"K": np.eye(3).tolist(), "dist": [0] * 5, "image_size": [1920, 1080]}))
    cases = [
        (["--model", str(tmp_path / "nope"), "--rgb", img], "model directory not found"),
        (["--model", str(bad_dir), "--rgb", img], "corrupt checkpoint"),
        (["--model", str(trained[0]), "--rgb", str(not_img)], "cannot read the image"),
        (["--model", str(trained[0]), "--rgb", img, "--depth", str(depth), "--camera", str(cam)], "differs from the image"),
        (["--model", str(trained[0]), "--rgb", img, "--depth", str(good_depth), "--camera", str(wrong_cam)],
         "calibrated for 1920x1080 images"),
    ]
    for argv, msg in cases:
        assert _cli([*argv, "--out", str(out), "--overlay", str(tmp_path / "o.png")]) == 1
        assert msg in capsys.readouterr().err
        assert not out.exists() and not (tmp_path / "o.png").exists()


def test_image_depth_through_the_dataset1_reader(tmp_path):
    np.save(tmp_path / "00001_rdepth.npy", np.full((4, 6), 500, np.uint16))
    cam = {"fx": 600.0, "fy": 610.0, "cx": 3.0, "cy": 2.0, "width": 6, "height": 4}
    (tmp_path / "00001_truth.json").write_text(json.dumps({"camera": cam}))
    (tmp_path / "00001.json").write_text(json.dumps({"file_name": "00001_rgb.png", "height": 4, "width": 6,
                                                      "annotations": []}))
    image = {"file_name": "00001_rgb.png", "depth_file": "00001_rdepth.npy", "truth_file": "00001_truth.json"}
    depth, camera = D.image_depth(image, root=tmp_path)
    assert depth.shape == (4, 6) and camera.fx == 600.0 and camera.cy == 2.0
    depth, camera = D.image_depth({"file_name": "00001_rgb.png"}, root=tmp_path)  # by name
    assert camera.fy == 610.0
    assert D.image_depth({"file_name": "img/0001_low.png"}, root=tmp_path) is None
    (tmp_path / "00001_truth.json").unlink()
    assert D.image_depth(image, root=tmp_path) is None  # no intrinsics: no mm error


def test_match_image_greedy_by_score_and_class(tiny):
    coco = _coco(tiny / "coco" / "tiny" / "test.json")
    gt = coco.imgToAnns[1]
    good = {"image_id": 1, "category_id": gt[0]["category_id"], "segmentation": gt[0]["segmentation"], "score": 0.9}
    worse = {**good, "score": 0.8}
    pairs, fps, fns = D.match_image(coco, [worse, good], 1, min_iou=0.5)
    assert [d["score"] for d, _ in pairs] == [0.9] and fps == [worse] and len(fns) == 1
    pairs, fps, fns = D.match_image(coco, [good], 1, min_iou=0.5, score_thresh=0.95)
    assert pairs == [] and fps == [] and len(fns) == 2


def test_summary_metrics_and_tables():
    t3 = {"segm": {"pluckable": {"AP50": 10.0, "AP70": 5.0, "AP90": 1.0}},
          "keypoints": {"pluckable": {"AP50": 20.0, "AP70": 8.0, "AP90": 2.0}}}
    m = {"backbone": "X101", "dataset": "dataset1", "profile": "cpu", "max_iter": 27, "input_min_size_train": [320],
         "table3": t3, "coco": {"bbox": {"AP": 1.0, "AP50": 2.0, "AP75": 0.5}},
         "p2": {"all": {"n_images": 4, "pluckable_precision": 0.5, "pluckable_recall": 0.25, "map50": 3.0,
                        "map50_95": 1.0}, "illumination": {}},
         "picking": {"all": {"n": 2, "pick_err_px_median": 4.0}, "pluckable": {"n": 1, "pick_err_px_median": 3.0}},
         "coco_sigmas": {"keypoints": {"pluckable": {"AP50": 7.0}}}, "box_map50": 3.0,
         "benchmark": {"train_s_per_iter": 2.0, "infer_ms_per_image": 100.0, "device": "cpu", "train_wall_s": 60.0,
                       "speedup_vs_fp32": 2.5, "components": {"fp32": {"trunk": 1.0}, "this profile": {"trunk": 0.5}}},
         "schedule": {"budget_s": 240.0}, "init": "scratch", "p2_operating": {"threshold": 0.3},
         "learning_curve": [{"iteration": 10, "train_s": 20.0, "bbox/AP50": 20.0},
                            {"iteration": 20, "train_s": 40.0, "bbox/AP50": 80.0}]}
    s = D.summary_metrics([m], serve={"outside_forward_fraction": 0.2})
    row = s["models"]["X101_dataset1"]
    # the budget, the curve and when it passed box AP50 50 (interpolated: 20 + 20 x 30 / 60 s)
    assert row.pop("budget_s") == 240.0 and row.pop("schedule") == {"budget_s": 240.0} and row.pop("init") == "scratch"
    assert row.pop("learning_curve") == m["learning_curve"] and row.pop("time_to_box50_s") == pytest.approx(30.0)
    assert row.pop("p2_operating") == {"threshold": 0.3}
    assert s == {"models": {"X101_dataset1": {
        "profile": "cpu", "table3": t3, "map50": 3.0, "box_map50": 3.0, "pluckable_kpt_AP50": 20.0,
        "coco_sigmas": {"keypoints": {"pluckable": {"AP50": 7.0}}}, "p2": {"precision": 0.5, "recall": 0.25},
        "picking": {"median_px": 3.0},
        "benchmark": {"train_s_per_iter": 2.0, "infer_ms_per_image": 100.0, "device": "cpu", "train_wall_s": 60.0,
                      "speedup_vs_fp32": 2.5}}},
        "train_total_s": 60.0, "serve_benchmark": {"outside_forward_fraction": 0.2}}
    assert D.component_table([m]).loc[("dataset1", "X101", "trunk"), "speed-up"] == 2.0
    t = D.target_table([m], CFG.targets).set_index("metric")
    assert t.loc["box_map50", "margin"] == -47.0 and not t.loc["box_map50", "met"]
    piv = D.table3_pivot([m])
    assert piv.loc[("dataset1", "X101"), ("keypoints", "pluckable", "AP70")] == 8.0
    paper = D.paper_table3([m])
    row = paper.loc[("dataset1", "X101", "kp", "pluckable")]
    assert row["lab AP50"] == 20.0 and row["P1 AP50"] == 92.71  # lab.papers.P1_TABLE3
    assert D.p2_table([m]).loc[("dataset1", "X101", "all"), "pluckable_recall"] == 0.25
    assert D.picking_table([m]).loc[("dataset1", "X101", "all"), "n"] == 2
    assert D.benchmark_table([m]).loc[("dataset1", "X101"), "iterations"] == 27
    assert D.coco_table([m]).loc[("dataset1", "X101"), "bbox AP50"] == 2.0


def test_paths_follow_params(tmp_path):
    cfg = _tiny_cfg(tmp_path)
    assert D.model_dir(cfg) == tmp_path / "models" / "R50-FPN_tiny"
    assert D.metrics_path(cfg) == tmp_path / "metrics" / "03_detectron2_R50-FPN_tiny.json"
    assert D.summary_path(cfg).name == "03_detectron2_backbones.json"
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "03_detectron2_backbones.json").write_text("{}")
    names = [*cfg.models, *cfg.chain]
    with pytest.raises(FileNotFoundError, match=f"03_detectron2_{names[0]}.json.*dvc repro detection@{names[0]}"):
        D.collect_models(cfg)
    for n in names:
        (tmp_path / "metrics" / f"03_detectron2_{n}.json").write_text(json.dumps({"backbone": n}))
    # a metrics file no detection stage declares (stage 06's real-picture model) is left out
    (tmp_path / "metrics" / "03_detectron2_R50-FPN_sdi.json").write_text('{"backbone": "sdi"}')
    assert D.collect_models(cfg) == [{"backbone": n} for n in names]


def test_write_loss_csv(tmp_path):
    D.write_loss_csv(tmp_path / "l.csv", {"total_loss": [[0, 2.0], [1, 1.5]], "loss_mask": [[1, 0.25]], "lr": [[0, 1]]})
    assert (tmp_path / "l.csv").read_text().splitlines() == ["iteration,loss_mask,total_loss", "0,nan,2", "1,0.25,1.5"]


def _profile(**kw) -> D.Profile:
    base = {"max_iter": {"dataset1": 2}, "iter_factor": {"R50-FPN": 1.0, "X101": 1.0}, "steps": [0.8], "base_lr": {},
            "opts": {}, "backbone_opts": {}, "dataset_opts": {}, "precision": "auto", "memory_format": "auto",
            "budget_s": {}, "epochs": {}, "min_iter": 1, "eval_points": 0, "patience": 0, "val_max_images": 0}
    return D.Profile(**{**base, **kw})


def test_short_schedules_drop_milestones_outside_the_schedule():
    from lab.detection import profile_opts

    opts = dict(zip(*[iter(profile_opts(_profile(), backbone="R50-FPN", dataset="dataset1"))] * 2))
    assert opts["SOLVER.MAX_ITER"] == 2 and opts["SOLVER.STEPS"] == ()
    opts = dict(zip(*[iter(profile_opts(_profile(max_iter={"dataset1": 90}), backbone="X101", dataset="dataset1"))] * 2))
    assert opts["SOLVER.STEPS"] == (72,)


def test_profile_iter_factor_and_backbone_opts():
    p = _profile(max_iter={"dataset1": 90, "dataset2": 40}, iter_factor={"X101": 0.3}, steps=[],
                 backbone_opts={"X101": {"MODEL.RPN.POST_NMS_TOPK_TEST": 50}}, opts={"INPUT.MIN_SIZE_TRAIN": [320]})
    opts = D.profile_opts(p, backbone="X101", dataset="dataset2")
    assert opts == ["SOLVER.MAX_ITER", 12, "SOLVER.STEPS", (), "TEST.EVAL_PERIOD", 0, "INPUT.MIN_SIZE_TRAIN", (320,),
                    "MODEL.RPN.POST_NMS_TOPK_TEST", 50]
    assert D.profile_opts(p, backbone="X101", dataset=None)[1] == 27  # no data set: the longest schedule
    with pytest.raises(ValueError, match="iter_factor has no entry for backbone 'R50-FPN'"):
        D.profile_opts(p, backbone="R50-FPN", dataset="dataset1")


def test_package_exports_are_real_and_import_light():
    import subprocess

    assert all(hasattr(D, n) for n in D.__all__) and not hasattr(D, "__getattr__")
    code = "import sys, lab.detection; print(sorted(m for m in ('torch', 'detectron2') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"  # python -m lab --help and the robot import it without torch


# --------------------------------------------------------------------------- CPU step: bf16, channels_last, fp32
def _tiny_d2cfg(tiny, tmp_path, name, *, precision=None, channels_last=None, backbone="R50-FPN"):
    from lab.datasets import register_coco_split

    js = tiny / "coco" / "tiny" / "train.json"
    ds = register_coco_split("tiny_step_train", js, "/")
    p = copy.deepcopy(PARAMS)
    p.update(profile="test", profiles={"test": {**TINY, **({"precision": precision} if precision else {}),
                                                **({} if channels_last is None else
                                                   {"memory_format": "channels_last" if channels_last else "contiguous"})}},
             seed=1)
    return D.build_config(backbone, _load(p), dataset=None, overrides={"DATASETS.TRAIN": (ds,)},
                          output_dir=tmp_path / name), [(ds, str(js), "/")]


def test_resolve_precision_falls_back_to_fp32(monkeypatch):
    import importlib

    T = importlib.import_module("lab.detection.train")  # the module (lab.detection.train is also a function)
    monkeypatch.setattr(T, "cpu_bf16_supported", lambda: False)
    assert T.resolve_precision("auto", device="cpu") == "fp32"
    assert T.resolve_precision("bf16", device="cpu") == "fp32"
    assert T.resolve_precision("auto", device="cuda") == "amp"
    monkeypatch.setattr(T, "cpu_bf16_supported", lambda: True)
    assert T.resolve_precision("auto", device="cpu") == "bf16"
    with pytest.raises(ValueError, match="precision must be"):
        T.resolve_precision("fp16", device="cpu")
    with pytest.raises(ConfigError, match="precision must be"):
        _load({**PARAMS, "profiles": {**PARAMS["profiles"], "cpu": {**PARAMS["profiles"]["cpu"], "precision": "half"}}})


def test_bf16_step_losses_finite_and_close_to_fp32(tiny, tmp_path):
    import torch
    from detectron2.engine import SimpleTrainer
    from detectron2.utils.events import EventStorage

    from lab.detection.benchmark import build_trainers, close_trainers
    from lab.detection.train import cpu_bf16_supported

    if not cpu_bf16_supported():
        pytest.skip("this CPU has no native bf16")
    c32, regs = _tiny_d2cfg(tiny, tmp_path, "fp32", precision="fp32", channels_last=False)
    c16, _ = _tiny_d2cfg(tiny, tmp_path, "bf16", precision="bf16", channels_last=True)
    assert c32.STRAWBERRY.PRECISION == "fp32" and c16.STRAWBERRY.PRECISION == "bf16"
    tr = build_trainers({"fp32": c32, "bf16": c16}, registrations=regs)
    assert type(tr["fp32"]._trainer) is SimpleTrainer and type(tr["bf16"]._trainer).__name__ == "Bf16Step"
    tr["bf16"].model.load_state_dict(tr["fp32"].model.state_dict())  # the same weights
    data = next(tr["fp32"]._trainer._data_loader_iter)
    losses = {}
    for name, bf16 in (("fp32", False), ("bf16", True)):
        torch.manual_seed(0)  # the same proposal sampling
        with EventStorage(0), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            losses[name] = {k: float(v.detach()) for k, v in tr[name].model(data).items()}
    assert set(losses["fp32"]) == set(losses["bf16"]) and "loss_keypoint" in losses["bf16"]
    # bf16 changes the proposals' ranking, so the sampled ROIs (and the per-ROI losses) differ a little;
    # the total is within 5 %, every term within 25 %
    assert sum(losses["bf16"].values()) == pytest.approx(sum(losses["fp32"].values()), rel=0.05)
    for k, v in losses["fp32"].items():
        assert np.isfinite(losses["bf16"][k]) and losses["bf16"][k] == pytest.approx(v, rel=0.25, abs=0.02), k
    with EventStorage(0) as storage:  # two real bf16 steps (channels_last: the key-point loss works)
        for _ in range(2):
            tr["bf16"]._trainer.run_step()
            storage.step()
        assert all(np.isfinite(v) for v, _ in storage.history("total_loss").values())
    close_trainers(tr)


def test_fp32_fallback_trains(tiny, tmp_path):
    cfg, regs = _tiny_d2cfg(tiny, tmp_path, "f", precision="fp32", channels_last=False)
    D.train(cfg, registrations=regs, num_processes=1)
    hist = json.loads((tmp_path / "f" / "loss_history.json").read_text())
    assert len(hist["total_loss"]) == 2 and all(np.isfinite(v) for _, v in hist["total_loss"])


def test_second_training_run_is_identical(tiny, tmp_path):
    """Fixed seed, thread count and deterministic algorithms: two cold runs give the same losses and weights."""
    import torch

    runs = []
    for name in ("a", "b"):
        cfg, regs = _tiny_d2cfg(tiny, tmp_path, name)
        D.train(cfg, registrations=regs, num_processes=1)
        runs.append((json.loads((tmp_path / name / "loss_history.json").read_text()),
                     torch.load(tmp_path / name / "model_final.pth", map_location="cpu", weights_only=False)["model"]))
    (ha, wa), (hb, wb) = runs
    assert ha["total_loss"] == hb["total_loss"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


@pytest.mark.parametrize("dataset", D.DATASETS)
def test_cpu_schedule_builds_for_every_backbone(dataset):
    prof = PARAMS["profiles"]["cpu"]
    for bb in D.BACKBONES:
        cfg = D.build_config(bb, CFG, dataset=dataset)
        assert cfg.SOLVER.BASE_LR == prof["base_lr"][bb] and cfg.SOLVER.MAX_ITER > 0
        assert cfg.STRAWBERRY.PRECISION in ("bf16", "fp32")
        assert cfg.STRAWBERRY.CHANNELS_LAST == D.resolve_memory_format(prof["memory_format"], precision=cfg.STRAWBERRY.PRECISION)
        assert cfg.MODEL.ROI_KEYPOINT_HEAD.NAME == "StrawberryKRCNNHead"
        sch = D.schedule(D.Profile(**prof), backbone=bb, dataset=dataset, n_train=100, ims_per_batch=2, step_s=1.0)
        assert sch["max_iter"] >= prof["min_iter"] and len(sch["steps"]) == len(prof["steps"])
        assert cfg.DATASETS.TEST == ((f"strawberry_{dataset}_{PARAMS['val_split']}",) if prof["eval_points"] else ())
        for k, v in prof["dataset_opts"].get(dataset, {}).items():
            node = cfg
            for part in k.split("."):
                node = node[part]
            assert node == (tuple(v) if isinstance(v, list) else v), k


# --------------------------------------------------------------------------- issue 21: paths, robot backbone, export
def test_forced_fp32_profile_resolves_to_the_measured_faster_layout(monkeypatch):
    """On a CPU without bf16 (forced here) ``auto`` trains fp32 in NCHW: channels_last made the fp32 step
    35 % slower on the AVX2 EPYC; with bf16 it takes channels_last (oneDNN's bf16 kernels are NHWC)."""
    import importlib

    T = importlib.import_module("lab.detection.train")
    monkeypatch.setattr(T, "cpu_bf16_supported", lambda: False)
    cfg = D.build_config("R50-FPN", CFG, dataset="dataset1")
    assert (cfg.STRAWBERRY.PRECISION, cfg.STRAWBERRY.CHANNELS_LAST) == ("fp32", False)
    monkeypatch.setattr(T, "cpu_bf16_supported", lambda: True)
    cfg = D.build_config("R50-FPN", CFG, dataset="dataset1")
    assert (cfg.STRAWBERRY.PRECISION, cfg.STRAWBERRY.CHANNELS_LAST) == ("bf16", True)
    assert D.compute_path("bf16", True) == "bf16+channels_last"
    assert D.cpu_isa() in ("AMX-BF16", "AVX-512-BF16", "AVX-512", "AVX2", "default")
    with pytest.raises(ConfigError, match="memory_format must be one of"):
        _load({**PARAMS, "profiles": {**PARAMS["profiles"], "cpu": {**PARAMS["profiles"]["cpu"], "memory_format": "nhwc"}}})


def test_robot_backbone_config_builds_and_trains_two_iterations(tiny, tmp_path):
    """The robot's RegNetY-400MF-FPN: Detectron-2's RegNet under its FPN, built from the lab's yacs file,
    GN with gcd(width, 32) groups, trains two real steps with finite losses."""
    import torch
    from detectron2.modeling import build_model

    from lab.detection.backbones import register_backbones

    cfg = D.build_config("RegNetY-400MF-FPN", CFG, dataset="dataset1")
    assert cfg.MODEL.BACKBONE.NAME == "build_regnet_fpn_backbone" and cfg.MODEL.REGNETS.SE_RATIO == 0.25
    register_backbones()
    D.register_heads()
    trunk = build_model(cfg).backbone.bottom_up
    n_r50 = 23.5e6  # ResNet-50 trunk parameters
    assert sum(p.numel() for p in trunk.parameters()) < 0.2 * n_r50
    assert any(isinstance(m, torch.nn.GroupNorm) for m in trunk.modules())
    c, regs = _tiny_d2cfg(tiny, tmp_path, "regnet", precision="fp32", backbone="RegNetY-400MF-FPN")
    D.train(c, registrations=regs, num_processes=1)
    hist = json.loads((tmp_path / "regnet" / "loss_history.json").read_text())
    assert len(hist["total_loss"]) == 2 and all(np.isfinite(v) for _, v in hist["total_loss"])
    assert "MODEL.REGNETS" in (tmp_path / "regnet" / "config.yaml").read_text().replace("\n  REGNETS:", "MODEL.REGNETS")


def test_export_matches_the_pytorch_outputs(trained, tiny):
    """The OpenVINO backbone (f32) gives the PyTorch model's boxes, masks and key-points within
    ``MATCH_TOLERANCE``; a missing export is an error naming the file."""
    pytest.importorskip("openvino")
    from lab.detection.export import MATCH_TOLERANCE, export_for_inference

    import shutil

    model_dir, metrics = trained
    assert metrics["benchmark"]["exported_ms"] > 0 and metrics["benchmark"]["isa"] == D.cpu_isa()  # the stage exported it
    shutil.rmtree(model_dir / "exported")
    rgb = D.read_rgb(sorted((tiny / "imgs").glob("*.png"))[0])
    assert D.load_predictor(model_dir).exported is False  # auto: no export, the PyTorch model
    with pytest.raises(FileNotFoundError, match="backbone.xml"):
        D.load_predictor(model_dir, exported="always")
    ir = export_for_inference(model_dir, rgb)
    assert ir.is_file() and ir.with_suffix(".bin").is_file()
    torch_p = D.load_predictor(model_dir, exported="never")
    ov_p = D.use_exported(D.load_predictor(model_dir, exported="never"), model_dir, precision="f32")
    assert torch_p.exported is False and type(ov_p.model.backbone).__name__ == "OpenVINOBackbone"
    a = torch_p(rgb[:, :, ::-1].copy())["instances"]
    b = ov_p(rgb[:, :, ::-1].copy())["instances"]
    assert len(a) == len(b) > 0
    tol = MATCH_TOLERANCE
    assert np.abs(a.pred_boxes.tensor.numpy() - b.pred_boxes.tensor.numpy()).max() <= tol["box_px"]
    assert np.abs(a.scores.numpy() - b.scores.numpy()).max() <= tol["score"]
    assert np.abs(a.pred_keypoints[..., :2].numpy() - b.pred_keypoints[..., :2].numpy()).max() <= tol["keypoint_px"]
    for ma, mb in zip(a.pred_masks.numpy(), b.pred_masks.numpy()):
        if ma.any() or mb.any():
            assert (ma & mb).sum() / (ma | mb).sum() >= tol["mask_iou"]
    bench = D.inference_benchmark(model_dir, [rgb], warmup=0)
    assert bench["forward_ms"] > 0 and bench["exported_ms"] > 0 and bench["n_images"] == 1


def test_targets_are_params_and_a_bad_comparison_is_named():
    assert CFG.targets.model == "R50-FPN_dataset1" and CFG.targets.all_models_box_map50 == 50.0
    assert [t.op for t in CFG.targets.metrics].count("<=") == 1
    bad = {**PARAMS, "targets": {**PARAMS["targets"], "metrics": [{"metric": "box_map50", "op": "=>", "target": 90.0}]}}
    with pytest.raises(ConfigError, match="op of 'box_map50'"):
        load_config(D.DetectionConfig, bad, section="detection")


def test_budget_table_and_learning_curves_against_training_time():
    """Table III at equal training time: when each model's val box AP50 first passed 50, a model that never did
    says so, and a P1 backbone the profile leaves out is a row that says why (no 0.5 shown as a result)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def model(bb, aps, step):
        return {"backbone": bb, "dataset": "dataset1", "init": "scratch", "max_iter": 100, "box_map50": aps[-1],
                "schedule": {"budget_s": 240.0, "best_iteration": 100}, "benchmark": {"train_s_per_iter": step},
                "learning_curve": [{"iteration": 20 * (i + 1), "train_s": 20 * (i + 1) * step, "bbox/AP50": a,
                                    "segm/AP50": a, "keypoints/AP50": a / 2} for i, a in enumerate(aps)]}

    ms = [model("R50-FPN", [10, 40, 60, 70, 80], 2.4), model("X101-FPN", [1, 5, 10, 20, 30], 2.4)]
    t = D.budget_table(ms, untrained=("X101_dataset1",))
    assert t.loc["R50-FPN_dataset1", "min to val box 50"] == pytest.approx((96 + 48 * 0.5) / 60)
    assert t.loc["R50-FPN_dataset1", "budget min"] == 4.0 and t.loc["R50-FPN_dataset1", "note"] == ""
    assert np.isnan(t.loc["X101-FPN_dataset1", "min to val box 50"])
    assert t.loc["X101-FPN_dataset1", "note"] == "below 50 within its budget"
    assert "not trained by this profile" in t.loc["X101_dataset1", "note"]
    lc = D.learning_curve_table(ms)
    assert len(lc) == 10 and lc.loc[("R50-FPN_dataset1", 100), "train min"] == pytest.approx(4.0)
    fig, axes = plt.subplots(1, 3)
    D.plot_learning_curves(axes, ms)
    # P1's R50-FPN segm / key-point pluckable AP50 on Dataset-1 drawn beside the curves
    labels = [line.get_label() for line in axes[1].get_lines()]
    assert any(lab.startswith("P1 R50-FPN dataset1") for lab in labels)
    assert axes[0].get_xlabel() == "training minutes (this machine)"
    plt.close(fig)


def test_a_chain_model_starts_from_the_earlier_model_and_measures_its_link(trained, tiny, tmp_path):
    """Issue 28: a chain model (init: the data set of an earlier model of its backbone) loads that model's
    weights, and link_against_scratch trains its twin from scratch on the same schedule and records both."""
    import dataclasses
    import shutil

    first, _ = trained
    base = _tiny_cfg(tiny)
    cfg = dataclasses.replace(base, init="dataset1", models_dir=str(tmp_path / "models"),
                              metrics_dir=str(tmp_path / "metrics"))
    shutil.copytree(first, tmp_path / "models" / "R50-FPN_dataset1")
    m = D.train_and_evaluate(cfg, benchmark=False, timing=False)
    assert m["init"] == "dataset1" and str(tmp_path / "models" / "R50-FPN_dataset1" / "model_final.pth") in (
        D.model_dir(cfg) / "config.yaml").read_text()
    link = D.link_against_scratch(cfg, m)
    assert link["init"] == "dataset1" and link["iterations"] == {"from_init": 2, "scratch": 2}
    twin = json.loads((D.model_dir(cfg) / "scratch_twin.json").read_text())
    assert twin["init"] == "scratch" and link["box_map50"]["scratch"] == twin["box_map50"]
    assert link["box_map50"]["gain"] == pytest.approx(m["box_map50"] - twin["box_map50"])
    assert json.loads(D.metrics_path(cfg).read_text())["link"] == link
    row = D.summary_metrics([m])["models"]["R50-FPN_tiny"]
    assert row["link"] == link and row["init"] == "dataset1"


@pytest.mark.slow
@pytest.mark.parametrize("backbone", list(D.BACKBONES))
def test_the_paper_profile_trains_two_iterations(backbone, tiny, tmp_path):
    """Issue 32: P1's `paper` profile (its full heads, batch 4, its warm-up and LR steps as fractions of the
    schedule) builds and trains on a CPU for 2 iterations, its iterations overridden; only the input size is
    the tiny set's (128 px) and the data loader runs in this process."""
    p = copy.deepcopy(PARAMS)
    p.update(dataset="tiny", profile="paper", seed=1, coco_root=str(tiny / "coco"), models_dir=str(tmp_path / "m"),
             metrics_dir=str(tmp_path / "x"))
    p["profiles"]["paper"]["max_iter"] = {"tiny": 2}
    cfg = _load(p)
    js = tiny / "coco" / "tiny" / "train.json"
    from lab.datasets import register_coco_split

    name = register_coco_split("tiny_paper_train", js, "/")
    d2 = D.build_config(backbone, cfg, dataset=None, output_dir=tmp_path / backbone, overrides={
        "DATASETS.TRAIN": (name,), "INPUT.MIN_SIZE_TRAIN": (128,), "INPUT.MAX_SIZE_TRAIN": 160,
        "DATALOADER.NUM_WORKERS": 0, "SOLVER.WARMUP_ITERS": 1})
    paper = PARAMS["profiles"]["paper"]
    assert d2.SOLVER.IMS_PER_BATCH == paper["opts"]["SOLVER.IMS_PER_BATCH"] and d2.SOLVER.MAX_ITER == 2
    assert d2.MODEL.ROI_KEYPOINT_HEAD.CONV_DIMS == (512,) * 8 and d2.STRAWBERRY.PATIENCE == paper["patience"]
    D.train(d2, registrations=[(name, str(js), "/")], num_processes=1)
    hist = json.loads((tmp_path / backbone / "loss_history.json").read_text())
    assert len(hist["total_loss"]) == 2 and all(np.isfinite(v) for _, v in hist["total_loss"])
    assert (tmp_path / backbone / "model_final.pth").is_file()
