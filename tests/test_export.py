"""lab.detection.export: the OpenVINO backbone runs only where it was measured faster, on the weights it came
from, and never on CUDA (issue 29). A tiny untrained RegNetY-400MF-FPN (the robot's backbone, 128 px) stands in
for a trained model: the decision and the checks do not depend on what the weights learnt."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from lab import detection as D
from lab.config import load_params
from lab.params import load_config
from lab.detection.train import cpu_bf16_supported

pytest.importorskip("openvino")
from lab.detection import export as X  # noqa: E402

#: a 128 px model that always detects (score threshold 0): every head and the mask paste run
TINY_OPTS = {"INPUT.MIN_SIZE_TEST": 128, "INPUT.MAX_SIZE_TEST": 160, "MODEL.ROI_HEADS.SCORE_THRESH_TEST": 0.0,
             "TEST.DETECTIONS_PER_IMAGE": 4, "MODEL.RPN.POST_NMS_TOPK_TEST": 16}


def make_model_dir(folder, *, backbone="RegNetY-400MF-FPN", opts=None, seed=0):
    """An untrained lab model folder (config.yaml + model_final.pth) of ``backbone`` with ``opts``."""
    import torch
    from detectron2.checkpoint import DetectionCheckpointer
    from detectron2.modeling import build_model

    from lab.detection.backbones import register_backbones

    register_backbones()
    D.register_heads()
    params = load_config(D.DetectionConfig, load_params("detection"), section="detection")
    cfg = D.build_config(backbone, params, dataset="dataset1", overrides={**TINY_OPTS, **(opts or {})},
                         output_dir=folder)
    torch.manual_seed(seed)
    model = build_model(cfg).eval()
    folder.mkdir(parents=True, exist_ok=True)
    DetectionCheckpointer(model, save_dir=str(folder)).save("model_final")
    (folder / "config.yaml").write_text(cfg.dump())
    return folder


def frame(seed=0, size=(128, 160)):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(40, 100, (*size, 3), dtype=np.uint8)
    rgb[40:80, 50:90] = (200, 30, 40)
    return rgb


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = make_model_dir(tmp_path_factory.mktemp("export") / "regnet")
    X.export_for_inference(d, frame(), repeats=2)
    return d


def _write_choice(d, **changes):
    c = {**X.read_choice(d), **changes}
    (d / X.EXPORT_DIR / X.CHOICE).write_text(json.dumps(c))


def test_export_records_its_weights_and_the_same_run_decision(exported):
    info, choice = X.export_info(exported), X.read_choice(exported)
    assert info["weights_sha256"] == X.weights_sha256(exported) == choice["weights_sha256"]
    assert len(info["weights_sha256"]) == 64 and choice["cpu_isa"] == D.cpu_isa()
    precs = ["f32", "bf16"] if cpu_bf16_supported() else ["f32"]
    assert sorted(choice["exported_ms"]) == sorted(precs) and choice["pytorch_ms"] > 0
    best = min(precs, key=lambda k: choice["exported_ms"][k])
    faster = choice["exported_ms"][best] < 0.97 * choice["pytorch_ms"]
    assert choice["chosen"] == (f"openvino-{best}" if faster else "pytorch")
    assert choice["precision"] == (best if faster else None) and choice["reason"]
    # auto follows the file: the export exactly where it measured faster
    p = D.load_predictor(exported)
    assert p.exported is faster and (p.model.backbone._precision == best if faster else True)
    # the f32 IR computes the same features; bf16 moves them by its ~3 significant digits, no more
    assert choice["feature_max_rel_diff"]["f32"] < 1e-3
    if "bf16" in precs:
        assert 1e-4 < choice["feature_max_rel_diff"]["bf16"] < 0.1


def test_auto_takes_pytorch_unless_the_benchmark_chose_the_export_on_this_cpu(exported):
    saved = X.read_choice(exported)
    try:
        _write_choice(exported, chosen="openvino-f32", precision="f32", reason="forced")
        assert D.load_predictor(exported).exported is True
        _write_choice(exported, chosen="pytorch", precision=None, reason="slower")
        p = D.load_predictor(exported)
        assert p.exported is False and p.export_reason == "slower"
        _write_choice(exported, chosen="openvino-f32", precision="f32", cpu_isa="AVX2-elsewhere")
        p = D.load_predictor(exported)
        assert p.exported is False and "AVX2-elsewhere" in p.export_reason
        (exported / X.EXPORT_DIR / X.CHOICE).unlink()
        assert D.load_predictor(exported).exported is False          # never measured: PyTorch
        assert D.load_predictor(exported, exported="yes").exported is True   # asked for explicitly
    finally:
        (exported / X.EXPORT_DIR / X.CHOICE).write_text(json.dumps(saved))


def test_an_ir_of_other_weights_is_refused_or_ignored(exported, tmp_path, caplog):
    import shutil

    import torch

    d = tmp_path / "retrained"
    shutil.copytree(exported, d)
    _write_choice(d, chosen="openvino-f32", precision="f32")
    assert D.load_predictor(d).exported is True
    ckpt = torch.load(d / "model_final.pth", map_location="cpu", weights_only=False)
    name = next(iter(ckpt["model"]))
    ckpt["model"][name] = ckpt["model"][name] + 1.0                  # retrained: other weights, same file name
    torch.save(ckpt, d / "model_final.pth")
    with pytest.raises(X.StaleExportError, match="stale export"):
        D.load_predictor(d, exported="always")
    with caplog.at_level(logging.INFO, logger="lab.detection.inference"):
        p = D.load_predictor(d)
    assert p.exported is False and "stale export" in p.export_reason
    assert any("stale export" in r.getMessage() for r in caplog.records)
    (d / X.EXPORT_DIR / X.EXPORT_INFO).unlink()                        # an IR without its record: unknown weights
    with pytest.raises(X.StaleExportError, match="weights the IR came from are unknown"):
        D.load_predictor(d, exported="always")


def test_cuda_runs_the_pytorch_model_never_the_ir(exported, monkeypatch):
    import detectron2.engine
    import torch

    seen = {}

    class FakePredictor:
        def __init__(self, cfg):
            seen["device"] = cfg.MODEL.DEVICE
            self.cfg = cfg

    def no_ir(*a, **k):
        raise AssertionError("the OpenVINO backbone was swapped in on CUDA")

    saved = X.read_choice(exported)
    monkeypatch.setattr(X, "read_choice", lambda d: {**saved, "chosen": "openvino-f32", "precision": "f32"})
    assert X.export_choice(exported, device="cpu")[0] == "f32"        # the CPU would take the export
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(detectron2.engine, "DefaultPredictor", FakePredictor)
    monkeypatch.setattr(X, "use_exported", no_ir)
    p = D.load_predictor(exported)
    assert seen["device"] == "cuda" and p.exported is False and "cuda" in p.export_reason
    with pytest.raises(ValueError, match="for the CPU"):
        D.load_predictor(exported, exported="always")
    assert X.export_choice(exported, device="cuda")[0] is None


def test_inference_benchmark_names_what_auto_runs(exported):
    b = D.inference_benchmark(exported, [frame(1)], warmup=0)
    choice = X.read_choice(exported)
    want = choice["chosen"]
    assert b["chosen"] == want and b["forward_ms"] > 0 and b["exported_ms"] > 0
    assert b["infer_ms_per_image"] == (b["forward_ms"] if want == "pytorch" else b["exported_ms"])
