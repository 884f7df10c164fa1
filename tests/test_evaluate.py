"""``python -m lab evaluate`` and the sim-to-real stage's functions on a model built in seconds
(random weights: the scores are whatever they are, the plumbing is what is tested)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _datasets_fixtures import make_strawdi_root
from lab import detection as D
from lab.__main__ import main as lab_main
from lab.detection import offline
from lab.datasets import coco_image_root
from lab.params import load_config
from lab.schema import OKS_SIGMAS

#: a small R50-FPN at 128 px: built and saved, never trained
SMALL = {"INPUT.MIN_SIZE_TEST": 96, "INPUT.MAX_SIZE_TEST": 128, "MODEL.RPN.PRE_NMS_TOPK_TEST": 64,
         "MODEL.RPN.POST_NMS_TOPK_TEST": 16, "TEST.DETECTIONS_PER_IMAGE": 8, "MODEL.ROI_HEADS.SCORE_THRESH_TEST": 0.0}

DCFG = load_config(D.DetectionConfig, None, section="detection")


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A trained-model folder as the detection stage leaves it: model_final.pth + config.yaml."""
    from detectron2.checkpoint import DetectionCheckpointer
    from detectron2.modeling import build_model

    out = tmp_path_factory.mktemp("models") / "R50-FPN_dataset2"
    out.mkdir()
    D.register_heads()
    d2 = D.build_config("R50-FPN", DCFG, dataset="dataset2", overrides=SMALL, output_dir=out)
    DetectionCheckpointer(build_model(d2), save_dir=str(out)).save("model_final")
    (out / "config.yaml").write_text(d2.dump())
    return out


@pytest.fixture(scope="module")
def real_coco(tmp_path_factory):
    """The real-layout fixture converted by the CLI (val: 2 pictures, label-mask truth)."""
    tmp = tmp_path_factory.mktemp("real")
    root = make_strawdi_root(tmp / "StrawDI_Db1", per_split={"val": 2})
    out = tmp / "coco" / "val.json"
    out.parent.mkdir()
    assert lab_main(["convert", "--format", "sdi", "--root", str(root), "--out", str(out)]) == 0
    return out


def test_evaluate_cli_from_another_folder(model, real_coco, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # file_name resolves through info.image_root, not the working directory
    rc = lab_main(["evaluate", "--model", str(model), "--coco", str(real_coco), "--out", "m.json",
                   "--results", "r.json"])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["backbone"] == "R50-FPN" and m["trained_on"] == "dataset2" and m["n_eval_images"] == 2
    assert set(m["scores"]) >= {"table3", "coco", "p2", "picking"} and "picking_rows" not in m["scores"]
    assert m["scores"]["p2"]["all"]["n_images"] == 2 and m["split"] is None  # one CLI file: no single split
    results = json.loads((tmp_path / "r.json").read_text())
    assert results and {r["category_id"] for r in results} <= {1, 2} and {r["image_id"] for r in results} <= {1, 2}
    assert all(len(r["keypoints"]) == 15 and isinstance(r["segmentation"]["counts"], str) for r in results)
    assert "box AP:" in capsys.readouterr().out


def test_evaluate_scores_as_the_stage_does(model, real_coco):
    """Same results in, same numbers out: evaluate_model's scores are evaluation_metrics' own."""
    metrics, results = offline.evaluate_model(model, real_coco, cfg=DCFG, progress=False)
    gt = D.load_coco(real_coco)
    again = D.evaluation_metrics(gt, results, DCFG, image_root=coco_image_root(real_coco), oks_sigmas=list(OKS_SIGMAS))
    again.pop("picking_rows")
    assert json.dumps(again, sort_keys=True, default=str) == json.dumps(metrics["scores"], sort_keys=True, default=str)
    assert offline.headline(metrics["scores"])["box AP"] == metrics["scores"]["coco"]["bbox"]["AP"]


def test_evaluate_errors_name_the_file_and_write_nothing(model, real_coco, tmp_path, capsys):
    coco = json.loads(real_coco.read_text())
    bad = {"cats.json": dict(coco, categories=coco["categories"] + [{"id": 3, "name": "flower"}]),
           "kps.json": dict(coco, annotations=[dict(a, keypoints=a["keypoints"][:12]) for a in coco["annotations"]]),
           "nopics.json": dict(coco, info=dict(coco["info"], image_root="absent"))}
    expect = {"cats.json": "3 categories", "kps.json": "5 key-points, the split has [4]", "nopics.json": "not found"}
    for name, d in bad.items():
        (real_coco.parent / name).write_text(json.dumps(d))
        out = tmp_path / f"{name}.out"
        assert lab_main(["evaluate", "--model", str(model), "--coco", str(real_coco.parent / name),
                         "--out", str(out)]) == 1
        err = capsys.readouterr().err
        assert name in err and expect[name] in err and not out.exists(), err
    assert lab_main(["evaluate", "--model", str(tmp_path / "nomodel"), "--coco", str(real_coco),
                     "--out", str(tmp_path / "x.json")]) == 1
    assert "nomodel" in capsys.readouterr().err


def test_sim_to_real_skipped_without_pictures_and_run_with(model, real_coco, tmp_path):
    from lab import conversion as cv

    from lab.detection.sim_to_real import SimToRealStageConfig  # the sim2real section, issue 20's keys included

    cfg = load_config(SimToRealStageConfig, None, section="sim2real")
    cfg.coco_root, cfg.backbones, cfg.max_images = str(tmp_path / "coco"), ["R50-FPN"], 1
    cfg.results_dir = str(tmp_path / "sim2real")
    dcfg = load_config(D.DetectionConfig, None, section="detection")
    dcfg.models_dir, dcfg.metrics_dir = str(model.parent), str(tmp_path / "metrics")
    # the default root: annotations only -> skipped, with how to turn it on
    root = make_strawdi_root(tmp_path / "S", per_split={"val": 1, "test": 1}, pictures=False)
    cv.convert_sources({"sdi": {"format": "sdi-root", "root": str(root)}}, out_dir=cfg.coco_root, fractions={"test": 1},
                       seed=0, margin=1.0, skip_bad=False, label_min_iou=0.3)
    m = offline.sim_to_real(cfg, dcfg, progress=False)
    assert m["skipped"] and "convert.sdi_root" in m["how_to_enable"] and len(offline.gap_table(m)) == 0
    assert json.loads((tmp_path / "sim2real" / "skipped.json").read_text()) == m  # the stage's out exists
    # only test has pictures: it is used (sim2real.splits: test first, its render layouts dropped when given)
    root = make_strawdi_root(tmp_path / "S2", per_split={"test": 1})
    cv.convert_sources({"sdi": {"format": "sdi-root", "root": str(root)}}, out_dir=cfg.coco_root, fractions={"test": 1},
                       seed=0, margin=1.0, skip_bad=False, label_min_iou=0.3)
    (tmp_path / "metrics").mkdir()
    (tmp_path / "metrics" / "03_detectron2_R50-FPN_dataset2.json").write_text(json.dumps(
        {"coco": {"bbox": {"AP": 40.0}}, "p2": {"all": {"map50": 60.0}}}))
    m = offline.sim_to_real(cfg, dcfg, progress=False)
    assert not m["skipped"] and m["split"] == "test" and "not checked against the render layouts" in m["note"]
    t = offline.gap_table(m)
    row = t.loc[("R50-FPN", "box AP")]
    assert row["renders"] == 40.0 and row["gap"] == pytest.approx(row["real"] - 40.0)
    assert sorted(p.name for p in (tmp_path / "sim2real").iterdir()) == ["R50-FPN_dataset2_on_sdi_test.json"]
    assert not list(model.glob("sim2real*"))  # nothing written into the detection stage's out
    (title, image), = offline.real_examples(cfg, dcfg, m, score_thresh=0.0)
    assert title.startswith("R50-FPN on real test 1.png") and image.shape == (60, 80, 3)
    assert offline.real_examples(cfg, dcfg, offline.skipped_metrics("x"), score_thresh=0.0) == []


def test_stage_notebook_skips_cleanly_without_real_pictures(tmp_path):
    """The default pipeline: no real pictures -> a report saying how to turn the stage on."""
    from lab import conversion as cv
    from lab.config import project_root
    from lab.pipeline import run_notebook

    root = make_strawdi_root(tmp_path / "S", per_split={"test": 1}, pictures=False)
    cv.convert_sources({"sdi": {"format": "sdi-root", "root": str(root)}}, out_dir=tmp_path / "coco",
                       fractions={"test": 1}, seed=0, margin=1.0, skip_bad=False, label_min_iou=0.3)
    html = run_notebook(project_root() / "notebooks" / "06_sim_to_real.ipynb", tmp_path / "06.html",
                        section="sim2real", progress=False,
                        parameters={"coco_root": str(tmp_path / "coco"), "metrics": str(tmp_path / "m.json"),
                                    "results_dir": str(tmp_path / "res")})
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["skipped"] and "no real pictures" in m["reason"] and (tmp_path / "res" / "skipped.json").is_file()
    assert "To turn this stage on" in html.read_text() and "convert.sdi_root" in html.read_text()


# --------------------------------------------------------------------------- 3-D picking error (issue 24)
#: gates that keep a 1-px peduncle's 5 window pixels (the robot's min_valid_px 13 would not: see below)
LOOSE = {"score_thresh": 0.02, "offset_ratio": 0.25, "min_valid_px": 1, "depth_range_m": None}


def _peduncle_coco(tmp_path):
    """Three 100 x 100 images, one berry each (0.40 m, rows 30..69, cols 40..59) under a peduncle
    (col 50, rows 10..29) in front of mulch at 1.20 m; in image 2 the peduncle is a depth hole.
    Predictions: the berry's own mask; the picking pixel exact (1, 2) or 40 px to the side (3)."""
    from lab.detection.evaluate import load_coco

    poly = [[40.0, 30.0, 60.0, 30.0, 60.0, 70.0, 40.0, 70.0]]
    kp = [50, 20, 2, 50, 30, 2, 50, 70, 2, 40, 50, 2, 60, 50, 2]
    images = [{"id": i, "file_name": f"{i}.png", "height": 100, "width": 100} for i in (1, 2, 3)]
    anns = [{"id": i, "image_id": i, "category_id": 1, "bbox": [40, 30, 20, 40], "area": 800, "iscrowd": 0,
             "segmentation": poly, "keypoints": kp, "num_keypoints": 5, "berry_id": 10 + i} for i in (1, 2, 3)]
    coco = {"images": images, "annotations": anns, "categories": [{"id": 1, "name": "pluckable"},
                                                                    {"id": 2, "name": "unpluckable"}]}
    path = tmp_path / "gt.json"
    path.write_text(json.dumps(coco))
    results = [{"image_id": i, "category_id": 1, "bbox": [40, 30, 20, 40], "score": 0.9, "segmentation": poly,
                "keypoints": ([90, 20, 0.5] if i == 3 else [50, 20, 0.5]) + kp[3:]} for i in (1, 2, 3)]
    depths = {}
    for i in (1, 2, 3):
        d = np.full((100, 100), 1200, np.uint16)
        d[30:70, 40:60] = 400
        d[10:30, 50] = 0 if i == 2 else 410
        depths[i] = d
    return load_coco(path), results, depths


def test_picking_errors_move_a_background_window_to_the_berry_and_report_the_tail(tmp_path):
    from lab.camera import CameraModel

    cam = CameraModel(K=np.array([[500.0, 0, 50], [0, 500.0, 50], [0, 0, 1]]), dist=np.zeros(5), image_size=(100, 100))
    coco, results, depths = _peduncle_coco(tmp_path)
    true_xyz = np.array([0.0, -30 / 500 * 0.41, 0.41])    # the annotated 3-D picking point, on the peduncle
    out = D.picking_errors(coco, results, match_iou=0.5, half_window=2, margin_ratio=0.5, quantiles=(0.25, 0.75),
                           axis_offset_ratio=0.3, depth_lookup=lambda im: (depths[im["id"]], cam),
                           truth_lookup=lambda im: {10 + im["id"]: true_xyz}, gates=LOOSE)
    rows = {r["image_id"]: r for r in out["rows"]}
    assert rows[1]["depth_source"] == "picking_point" and rows[1]["pick_err_mm"] == pytest.approx(0.0, abs=1e-9)
    # the hole: the window sees only mulch (0.79 m too far), so the berry gives the depth:
    # near 0.40 m + 0.3 x 40 px x 0.4 m / 500 px = 0.4096 m
    z = 0.4 + 0.3 * 0.032
    assert rows[2]["depth_source"] == "mask"
    assert rows[2]["pick_err_mm"] == pytest.approx(np.linalg.norm([0, 30 / 500 * (0.41 - z), 0.41 - z]) * 1000)
    # 40 px to the side lands on the mulch too: depth from the berry, the lateral error stays (> 20 mm)
    lateral = np.linalg.norm(np.array([40 / 500 * z, -30 / 500 * z, z]) - true_xyz) * 1000
    assert rows[3]["depth_source"] == "mask" and rows[3]["pick_err_mm"] == pytest.approx(lateral) and lateral > 20
    for group in ("all", "pluckable", "visible"):
        s = out["summary"][group]
        errs = sorted(r["pick_err_mm"] for r in out["rows"])
        assert s["pick_err_mm_max"] == pytest.approx(lateral) and s["pick_err_mm_p50"] == pytest.approx(errs[1])
        assert s["pick_err_mm_p90"] == pytest.approx(np.percentile(errs, 90))
        assert s["pick_err_mm_p95"] == pytest.approx(np.percentile(errs, 95))
        assert s["pick_err_mm_over_20_share"] == pytest.approx(1 / 3)
    s = out["summary"]["occluded"]
    assert s["n"] == 0 and np.isnan(s["pick_err_mm_p95"]) and np.isnan(s["pick_err_mm_over_20_share"])
    # without the truth: the annotated 2-D point through the same rule (the peduncle's depth, 0.41 m)
    again = D.picking_errors(coco, results, match_iou=0.5, half_window=2, margin_ratio=0.5, quantiles=(0.25, 0.75),
                             axis_offset_ratio=0.3, depth_lookup=lambda im: (depths[im["id"]], cam), gates=LOOSE)
    assert again["rows"][0]["pick_err_mm"] == pytest.approx(0.0, abs=1e-9)


def test_pick_err_distribution_on_a_hand_made_list():
    from lab.detection.evaluate import pick_err_distribution

    d = pick_err_distribution([1.0, 3.0, 5.0, 7.0, 9.0, 11.0, 13.0, 15.0, 17.0, 100.0, float("nan")])
    assert d == pytest.approx({"pick_err_mm_p50": 10.0, "pick_err_mm_p90": 25.3, "pick_err_mm_p95": 62.65,
                               "pick_err_mm_max": 100.0, "pick_err_mm_over_20_share": 0.1})
    assert d["pick_err_mm_over_20_share"] == 0.1
    assert all(np.isnan(v) for v in pick_err_distribution([float("nan")]).values())


# --------------------------------------------------------------------------- issue 30: one rule, every caller
_CAM = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])


def _three_berries():
    """One 160 x 120 frame, mulch at 1.20 m, three 20 x 40 px berries (rows 40..79) under 3-px peduncles
    (rows 20..39): A at 0.40 m (cols 20..39, peduncle 0.41 m), its picking key-point seen; B at 0.50 m
    (cols 70..89, peduncle 0.51 m), its picking key-point scored under the gate (estimated from top + axis);
    C (cols 120..139) a berry of depth holes. Returns depth, masks (3, H, W), boxes XYXY, key-points (3, 5, 3)."""
    depth = np.full((120, 160), 1200, np.uint16)
    masks = np.zeros((3, 120, 160), bool)
    for j, (c0, z) in enumerate(((20, 400), (70, 500), (120, 0))):
        masks[j, 40:80, c0:c0 + 20] = True
        depth[40:80, c0:c0 + 20] = z
        if z:
            depth[20:40, c0 + 9:c0 + 12] = z + 10
    boxes = np.array([[c0, 40, c0 + 20, 80] for c0 in (20, 70, 120)], dtype=float)
    kps = np.array([[[c + 10, 30, s], [c + 10, 41, 0.9], [c + 10, 78, 0.9], [c + 1, 60, 0.9], [c + 18, 60, 0.9]]
                    for c, s in ((20, 0.9), (70, 0.01), (120, 0.9))], dtype=float)
    kps[1, 0, :2] = (95, 25)    # B's unseen picking key-point lies off the berry; the rule estimates it
    return depth, masks, boxes, kps


class _FakePredictor:
    """A Detectron-2 predictor returning fixed instances (the frame's berries), with the model's picking keys."""

    def __init__(self, masks, boxes, kps, strawberry):
        import torch
        from detectron2.structures import Boxes, Instances

        n = len(masks)
        self.inst = Instances(masks.shape[1:], pred_classes=torch.zeros(n, dtype=torch.int64),
                              scores=torch.full((n,), 0.9), pred_boxes=Boxes(torch.tensor(boxes, dtype=torch.float32)),
                              pred_masks=torch.tensor(masks), pred_keypoints=torch.tensor(kps, dtype=torch.float32))
        self.cfg = type("Cfg", (), {"STRAWBERRY": strawberry})()

    def __call__(self, bgr):
        return {"instances": self.inst}


def test_the_evaluation_and_the_robot_loop_give_the_same_3d_points(tmp_path):
    """One frame through the evaluation's per-berry 3-D point (picking_errors, params.yaml's gates) and the
    robot loop (frame_targets with the model detector's path: predict_instances -> Instance): the same points,
    the same rejection."""
    import dataclasses
    from types import SimpleNamespace

    from pycocotools import mask as mask_utils

    from lab import robot
    from lab.camera import CameraModel, RigidTransform
    from lab.config import load_params
    from lab.detection.evaluate import load_coco
    from lab.robot.detectors import _as_instance

    depth, masks, boxes, kps = _three_berries()
    cam = CameraModel(K=_CAM, dist=np.zeros(5), image_size=(160, 120))
    pk = load_params("detection")["picking"]
    st = SimpleNamespace(KEYPOINT_VISIBLE_THRESH=pk["keypoint_visible_thresh"], DEPTH_HALF_WINDOW=pk["depth_half_window_px"],
                         PICKING_OFFSET_RATIO=pk["offset_ratio"])
    pred = _FakePredictor(masks, boxes, kps.astype(np.float32), st)

    def detector(frame):
        return [_as_instance(o) for o in D.predict_instances(pred, frame.rgb, depth=frame.depth, K=cam.K,
                                                             polygons=False, windowed=True)]

    cfg = dataclasses.replace(load_config(robot.RobotConfig, None, section="robot"), min_score=0.0, require_visible=False)
    cands = robot.frame_targets(np.zeros((120, 160, 3), np.uint8), depth, cam, detector=detector,
                                T_base_cam=RigidTransform(np.eye(3), np.zeros(3)), cfg=cfg)
    # the same berries as a COCO ground truth and results (RLE masks: exactly these pixels)
    rles = []
    for m in masks:
        r = mask_utils.encode(np.asfortranarray(m.astype(np.uint8)))
        rles.append({"size": r["size"], "counts": r["counts"].decode()})
    xywh = [[b[0], b[1], b[2] - b[0], b[3] - b[1]] for b in boxes.tolist()]
    truth = kps.copy()
    truth[:, :, 2] = 2
    truth[1, 0, :2] = (80, 31.75)
    anns = [{"id": j + 1, "image_id": 1, "category_id": 1, "bbox": xywh[j], "area": 800, "iscrowd": 0,
             "segmentation": rles[j], "keypoints": truth[j].ravel().tolist(), "num_keypoints": 5} for j in range(3)]
    path = tmp_path / "gt.json"
    path.write_text(json.dumps({"images": [{"id": 1, "file_name": "1.png", "height": 120, "width": 160}],
                                "annotations": anns, "categories": [{"id": 1, "name": "pluckable"},
                                                                     {"id": 2, "name": "unpluckable"}]}))
    results = [{"image_id": 1, "category_id": 1, "bbox": xywh[j], "score": 0.9 - 0.1 * j, "segmentation": rles[j],
                "keypoints": kps[j].ravel().tolist()} for j in range(3)]
    out = D.picking_errors(load_coco(path), results, match_iou=0.5, half_window=pk["depth_half_window_px"],
                           margin_ratio=pk["depth_margin_ratio"], quantiles=pk["depth_quantiles"],
                           axis_offset_ratio=pk["depth_axis_offset_ratio"], depth_lookup=lambda im: (depth, cam))
    rows = out["rows"]   # matched by score: A, B, C
    assert [round(r["pick_kp_score"], 2) for r in rows] == [0.9, 0.01, 0.9] and len(cands) == 3
    est = load_params("detection")["picking"]["estimate_unseen"]  # the low-score picking point: estimated or kept
    assert [r["picking_estimated"] for r in rows] == [False, est, False]
    for c, r in zip(cands, rows[:2]):   # (the envelope may still skip them: this rig is the identity)
        assert c.position is not None and r["reject_reason"] is None and not (c.skip or "").startswith(("no ", "depth"))
        assert np.allclose(c.position, r["pick_xyz"], rtol=0, atol=1e-12)
    # A: 15 peduncle pixels >= robot.min_valid_px 13: the peduncle's depth; B: the estimated pixel on its peduncle
    assert rows[0]["depth_source"] == "picking_point" and rows[0]["pick_xyz"][2] == pytest.approx(0.41)
    if est:
        assert rows[1]["pick_xyz"][2] == pytest.approx(0.51) and rows[1]["pick_rule_err_px"] == pytest.approx(0.0)
    else:  # kept where the heat-map puts it: the rule's pixel is the raw key-point
        assert rows[1]["pick_rule_err_px"] == pytest.approx(rows[1]["pick_err_px"])
    assert rows[1]["pick_err_px"] > 15    # the raw key-point (P1's key-point error) is kept as it was
    # C: no depth of its own, mulch all around: rejected by both, never 1.20 m
    assert cands[2].position is None and cands[2].skip.startswith("no valid depth on the berry's box; the picking window's 1.200 m")
    assert rows[2]["pick_xyz"] is None and rows[2]["reject_reason"].startswith("no valid depth on the berry's mask; the picking window's 1.200 m")
    assert out["summary"]["all"]["rejected"] == 1 and np.isnan(rows[2]["pick_err_mm"])


def test_pick_tail_causes_and_the_top_fallback_on_the_tail(tmp_path):
    from lab.camera import CameraModel
    from lab.detection.evaluate import TAIL_CAUSES, pick_tail_causes

    cam = CameraModel(K=np.array([[500.0, 0, 50], [0, 500.0, 50], [0, 0, 1]]), dist=np.zeros(5), image_size=(100, 100))
    coco, results, depths = _peduncle_coco(tmp_path)
    true_xyz = np.array([0.0, -30 / 500 * 0.41, 0.41])
    kw = dict(match_iou=0.5, half_window=2, margin_ratio=0.5, quantiles=(0.25, 0.75), axis_offset_ratio=0.3,
              depth_lookup=lambda im: (depths[im["id"]], cam), truth_lookup=lambda im: {10 + im["id"]: true_xyz})
    rows = D.picking_errors(coco, results, gates=LOOSE, **kw)["rows"]
    assert [r["pick_kp_score"] for r in rows] == [0.5] * 3
    assert [r["top_to_box_top_px"] for r in rows] == [0.0] * 3 and [r["picking_source"] for r in rows] == ["keypoint"] * 3
    # the tail is image 3 (40 px to the side): its key-point scored 0.5, its depth the berry's
    t = pick_tail_causes(rows, score_thresh=0.6, top_gap_px=10.0)
    assert (t["n"], t["n_tail"], t["count"]["low_score"]) == (3, 1, 1) and sum(t["share"].values()) == pytest.approx(1.0)
    t = pick_tail_causes(rows, score_thresh=0.1, top_gap_px=10.0)
    assert t["count"]["berry_depth"] == 1 and set(t["share"]) == set(TAIL_CAUSES)
    # the key-point score gate at 0.6: the mask's top (49.5, 30) replaces the picking key-point, 10 mm from the truth
    fixed = D.picking_errors(coco, results, gates={**LOOSE, "top_fallback_thresh": 0.6}, **kw)
    assert [r["picking_source"] for r in fixed["rows"]] == ["mask_top"] * 3
    assert fixed["summary"]["all"]["pick_err_mm_max"] < 20 < D.picking_errors(coco, results, gates=LOOSE, **kw)[
        "summary"]["all"]["pick_err_mm_max"]
    assert np.isnan(pick_tail_causes(fixed["rows"], score_thresh=0.6, top_gap_px=10.0)["share"]["other"])
