"""Exported CPU inference: a trained model's backbone (trunk + FPN) compiled by OpenVINO.

Measured on the 2-core lab machines (issue 21): the backbone is where a CPU frame goes (R50-FPN:
~70 % of the forward pass), and OpenVINO's CPU plugin runs it 3-5x faster than PyTorch's eager fp32
(TorchScript tracing gave nothing: the same oneDNN kernels). The region proposals, ROI heads and
post-processing stay Detectron-2's own PyTorch code, so the outputs are the same model's: boxes,
masks and key-points match the PyTorch path within :data:`MATCH_TOLERANCE` (tests/test_export.py).

- :func:`export_backbone` writes ``<model_dir>/exported/backbone.xml`` (+ ``.bin``, OpenVINO IR with a
  dynamic input size), atomically;
- :class:`OpenVINOBackbone` is a drop-in Detectron-2 ``Backbone`` that runs that IR (compiled once,
  for any input size);
- :func:`use_exported` swaps it into a predictor; :func:`lab.detection.load_predictor` does so when the
  export exists (``exported="auto"``), which is how ``lab serve`` and ``lab evaluate`` use it.

An export has to pay (issue 29): :func:`choose_export` times the PyTorch predictor and the exported one
(f32 and, where the CPU has bf16 units, OpenVINO's bf16 ``INFERENCE_PRECISION_HINT``) on the same frames,
interleaved, and writes ``<model_dir>/exported/choice.json`` ({"pytorch_ms", "exported_ms", "chosen",
"precision", "reason", "cpu_isa", "weights_sha256", "feature_max_rel_diff"}); ``exported="auto"`` runs the
export only where that file says it was faster on this CPU and was measured on the current weights.
Every export records the SHA-256 of the ``model_final.pth`` it came from (``export.json``): an IR of other
weights is refused (``exported="always"``) or ignored with a logged reason (``auto``), never run.
On CUDA the PyTorch model always runs (the IR is a CPU plugin's).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
import time
import warnings
from pathlib import Path

__all__ = ["EXPORT_DIR", "BACKBONE_IR", "EXPORT_INFO", "CHOICE", "MATCH_TOLERANCE", "StaleExportError",
           "openvino_available", "exported_backbone_path", "weights_sha256", "export_info", "export_staleness",
           "read_choice", "export_choice", "example_hw", "export_backbone", "export_for_inference", "feature_rel_diff",
           "choose_export", "OpenVINOBackbone", "use_exported"]

log = logging.getLogger(__name__)

#: the export's folder inside a model directory, and the backbone's IR file in it
EXPORT_DIR = "exported"
BACKBONE_IR = "backbone.xml"
#: what the export came from ({"weights_sha256", "example_hw"}) and the same-run speed decision, next to the IR
EXPORT_INFO = "export.json"
CHOICE = "choice.json"
#: exported vs PyTorch outputs on the same image, f32: box corners and key-points (px), scores, mask IoU
MATCH_TOLERANCE = {"box_px": 0.5, "keypoint_px": 1.0, "score": 0.01, "mask_iou": 0.95}


def openvino_available() -> bool:
    """True when the ``openvino`` package imports (its telemetry switched off: the lab runs offline)."""
    os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


def exported_backbone_path(model_dir: str | os.PathLike) -> Path:
    """``<model_dir>/exported/backbone.xml``."""
    return Path(model_dir) / EXPORT_DIR / BACKBONE_IR


class StaleExportError(ValueError):
    """The exported IR was made from other weights than the model folder's ``model_final.pth``."""


def weights_sha256(model_dir: str | os.PathLike) -> str:
    """SHA-256 (hex) of ``<model_dir>/model_final.pth``."""
    h = hashlib.sha256()
    with open(Path(model_dir) / "model_final.pth", "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def export_info(model_dir: str | os.PathLike) -> dict | None:
    """``<model_dir>/exported/export.json`` (None: absent or unreadable)."""
    return _read_json(Path(model_dir) / EXPORT_DIR / EXPORT_INFO)


def export_staleness(model_dir: str | os.PathLike) -> str | None:
    """Why the export of ``model_dir`` must not run (None: it matches the current weights)."""
    info = export_info(model_dir)
    if info is None or not info.get("weights_sha256"):
        return (f"{Path(model_dir) / EXPORT_DIR / EXPORT_INFO}: missing, so the weights the IR came from are unknown "
                "(export it again: lab.detection.export_for_inference)")
    now = weights_sha256(model_dir)
    if info["weights_sha256"] != now:
        return (f"{exported_backbone_path(model_dir)} was exported from model_final.pth sha256 "
                f"{info['weights_sha256'][:12]}..., the folder's weights are now {now[:12]}...: a stale export "
                "(export it again: lab.detection.export_for_inference)")
    return None


def read_choice(model_dir: str | os.PathLike) -> dict | None:
    """``<model_dir>/exported/choice.json`` written by :func:`choose_export` (None: absent)."""
    return _read_json(Path(model_dir) / EXPORT_DIR / CHOICE)


def export_choice(model_dir: str | os.PathLike, *, device: str = "cpu") -> tuple[str | None, str]:
    """What ``exported="auto"`` runs: ``(precision, reason)`` -- the IR's OpenVINO precision, or None for
    the PyTorch model, and why. The export runs only on a CPU, when openvino imports, the IR matches the
    current weights and the same-run benchmark (:func:`choose_export`) on this CPU found it faster."""
    from .train import cpu_isa

    if not str(device).startswith("cpu"):
        return None, f"device {device}: the PyTorch model (the OpenVINO IR is for the CPU)"
    if not exported_backbone_path(model_dir).is_file():
        return None, "no export"
    if not openvino_available():
        return None, "openvino does not import"
    stale = export_staleness(model_dir)
    if stale:
        return None, stale
    choice = read_choice(model_dir)
    if choice is None:
        return None, "no same-run benchmark of the export (choice.json): the PyTorch model"
    if choice.get("weights_sha256") != export_info(model_dir)["weights_sha256"]:
        return None, "choice.json was measured on other weights: the PyTorch model"
    if choice.get("cpu_isa") != cpu_isa():
        return None, f"choice.json was measured on a {choice.get('cpu_isa')} CPU, this one is {cpu_isa()}: the PyTorch model"
    if choice.get("chosen") == "pytorch" or not choice.get("precision"):
        return None, str(choice.get("reason", "the benchmark chose PyTorch"))
    return str(choice["precision"]), str(choice.get("reason", ""))


def _feature_names(backbone) -> list[str]:
    return list(backbone.output_shape())


def export_backbone(model, model_dir: str | os.PathLike, *, example_hw: tuple[int, int]) -> Path:
    """Convert ``model.backbone`` (a Detectron-2 GeneralizedRCNN's, eval mode) to OpenVINO IR with a
    dynamic (1, 3, H, W) input, traced on a zero image of ``example_hw`` (multiples of the backbone's
    size divisibility), written to :func:`exported_backbone_path` through a temporary folder."""
    os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")  # the converter's usage statistics: the lab runs offline
    import openvino as ov
    import torch

    backbone = model.backbone.eval()
    names = _feature_names(backbone)

    class _Tuple(torch.nn.Module):
        def __init__(self, b):
            super().__init__()
            self.b = b

        def forward(self, x):
            out = self.b(x)
            return tuple(out[k] for k in names)

    h, w = (int(v) for v in example_hw)
    div = max(int(getattr(backbone, "size_divisibility", 0) or 1), 1)
    if h % div or w % div:
        raise ValueError(f"example_hw {h}x{w} is not a multiple of the backbone's size divisibility {div}")
    example = torch.zeros(1, 3, h, w).to(memory_format=torch.contiguous_format)
    # the PyTorch weights may be channels_last (the training layout): the export is layout-free
    wrapped = _Tuple(backbone).to(memory_format=torch.contiguous_format)
    with torch.no_grad(), warnings.catch_warnings():
        # Detectron-2's Conv2d tests `x.numel() == 0 and self.training` (False in eval mode for any input):
        # the tracer warns that the Python bool is frozen into the trace, which is exactly what holds here
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        ov_model = ov.convert_model(wrapped, example_input=example, input=[ov.PartialShape([1, 3, -1, -1])])
    for i, name in enumerate(names):
        ov_model.outputs[i].get_tensor().set_names({name})
    final = exported_backbone_path(model_dir)
    final.parent.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=final.parent.parent))
    try:
        ov.save_model(ov_model, str(tmp / BACKBONE_IR), compress_to_fp16=False)
        (tmp / EXPORT_INFO).write_text(json.dumps({"weights_sha256": weights_sha256(model_dir),
                                                   "example_hw": [h, w], "openvino": ov.__version__}, indent=1))
        if final.parent.exists():
            shutil.rmtree(final.parent)
        tmp.rename(final.parent)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return final


def example_hw(predictor, rgb) -> tuple[int, int]:
    """The (H, W) the predictor feeds its backbone for ``rgb`` ((H, W, 3) uint8): its test-time resize,
    padded up to the backbone's size divisibility."""
    h, w = predictor.aug.get_transform(rgb).apply_image(rgb).shape[:2]
    div = max(int(getattr(predictor.model.backbone, "size_divisibility", 0) or 1), 1)
    return (-(-h // div) * div, -(-w // div) * div)


def export_for_inference(model_dir: str | os.PathLike, rgb, *, images: list | None = None, repeats: int = 3) -> Path:
    """Export a trained model folder's backbone (:func:`export_backbone`), traced at the input size
    its predictor gives ``rgb`` (a typical frame, (H, W, 3) uint8 RGB), then decide whether it pays
    (:func:`choose_export` on ``images``, default ``[rgb]``)."""
    from .inference import load_predictor

    predictor = load_predictor(model_dir, exported="never")
    ir = export_backbone(predictor.model, model_dir, example_hw=example_hw(predictor, rgb))
    choose_export(model_dir, images or [rgb], repeats=repeats)
    return ir


def feature_rel_diff(a: dict, b: dict) -> float:
    """Largest ``max |a - b| / max |a|`` over the feature maps of two backbones' outputs ({name: tensor})."""
    out = 0.0
    for k, x in a.items():
        x, y = x.float(), b[k].float()
        out = max(out, float((x - y).abs().max()) / max(float(x.abs().max()), 1e-12))
    return out


def _precisions() -> list[str]:
    from .train import cpu_bf16_supported

    return ["f32", "bf16"] if cpu_bf16_supported() else ["f32"]


def choose_export(model_dir: str | os.PathLike, images: list, *, repeats: int = 3, warmup: int = 1,
                  precisions: list[str] | None = None, margin: float = 0.03) -> dict:
    """Time the PyTorch predictor and the exported one at each OpenVINO precision (``f32``; ``bf16`` where the
    CPU has bf16 units) on ``images`` ([(H, W, 3) uint8 RGB]), interleaved (every image ``repeats`` times,
    after ``warmup``), and write the decision to ``<model_dir>/exported/choice.json``.

    The export is chosen only where its median is below PyTorch's by more than ``margin`` (a tie runs the
    model itself). ``feature_max_rel_diff``: per precision, :func:`feature_rel_diff` of the IR's backbone
    features against PyTorch's on the first image. Returns the written dict."""
    import numpy as np
    import torch

    from .inference import load_predictor
    from .train import cpu_isa

    if not images:
        raise ValueError("choose_export: no images")
    precisions = precisions or _precisions()
    sha = export_info(model_dir)["weights_sha256"]
    preds = {"pytorch": load_predictor(model_dir, exported="never")}
    for prec in precisions:
        preds[prec] = use_exported(load_predictor(model_dir, exported="never"), model_dir, precision=prec,
                                   num_threads=int(preds["pytorch"].cfg.STRAWBERRY.NUM_THREADS))
    ms: dict[str, list[float]] = {k: [] for k in preds}
    seq = [images[0]] * warmup + [im for im in images for _ in range(max(int(repeats), 1))]
    for i, rgb in enumerate(seq):
        bgr = np.ascontiguousarray(np.asarray(rgb)[:, :, ::-1])
        for k, p in preds.items():
            t = time.perf_counter()
            p(bgr)
            if i >= warmup:
                ms[k].append((time.perf_counter() - t) * 1000)
    med = {k: float(np.median(v)) for k, v in ms.items()}
    # backbone features of the first image, PyTorch vs each IR
    p0 = preds["pytorch"]
    bgr = np.ascontiguousarray(np.asarray(images[0])[:, :, ::-1])
    img = p0.aug.get_transform(bgr).apply_image(bgr)
    x = p0.model.preprocess_image([{"image": torch.as_tensor(img.astype("float32").transpose(2, 0, 1))}]).tensor
    with torch.no_grad():
        ref = p0.model.backbone(x)
        diff = {prec: feature_rel_diff(ref, preds[prec].model.backbone(x)) for prec in precisions}
    best = min(precisions, key=lambda k: med[k])
    faster = med[best] < (1 - margin) * med["pytorch"]
    choice = {"pytorch_ms": med["pytorch"], "exported_ms": {k: med[k] for k in precisions},
              "chosen": f"openvino-{best}" if faster else "pytorch", "precision": best if faster else None,
              "reason": (f"OpenVINO {best} {med[best]:.1f} ms vs PyTorch {med['pytorch']:.1f} ms per image "
                         f"({med['pytorch'] / med[best]:.2f}x, same run)") if faster else
                        (f"no export faster than PyTorch by {margin:.0%}: PyTorch {med['pytorch']:.1f} ms, "
                         + ", ".join(f"OpenVINO {k} {med[k]:.1f} ms" for k in precisions) + " per image (same run)"),
              "cpu_isa": cpu_isa(), "weights_sha256": sha, "feature_max_rel_diff": diff,
              "n_images": len(images), "repeats": int(repeats)}
    path = Path(model_dir) / EXPORT_DIR / CHOICE
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(choice, indent=1))
    tmp.replace(path)
    log.info("%s: %s", model_dir, choice["reason"])
    return choice


def _backbone_class():
    import numpy as np
    import torch
    from detectron2.modeling import Backbone

    class OpenVINOBackbone(Backbone):
        """A Detectron-2 backbone whose forward runs an exported IR: same ``output_shape``,
        ``size_divisibility`` and ``padding_constraints`` as the PyTorch backbone it replaces."""

        def __init__(self, ir_path, *, like, precision: str = "f32", num_threads: int = 0):
            super().__init__()
            os.environ.setdefault("OPENVINO_TELEMETRY_OPTOUT", "1")
            import openvino as ov

            ir_path = Path(ir_path)
            if not ir_path.is_file() or not ir_path.with_suffix(".bin").is_file():
                raise FileNotFoundError(f"{ir_path}: exported backbone (.xml + .bin) not found")
            self._core = ov.Core()
            try:
                self._model = self._core.read_model(str(ir_path))
            except Exception as exc:
                raise ValueError(f"{ir_path}: not a readable OpenVINO model ({exc})") from exc
            self._precision = str(precision)
            self._config = {"INFERENCE_PRECISION_HINT": precision, "PERFORMANCE_HINT": "LATENCY"}
            if num_threads > 0:
                self._config["INFERENCE_NUM_THREADS"] = int(num_threads)
            self._shapes = dict(like.output_shape())
            self._names = list(self._shapes)
            if len(self._model.outputs) != len(self._names):
                raise ValueError(f"{ir_path}: {len(self._model.outputs)} outputs, the model's backbone has "
                                 f"{len(self._names)} ({', '.join(self._names)}): export it again")
            self._size_divisibility = int(getattr(like, "size_divisibility", 0) or 0)
            self._padding_constraints = dict(getattr(like, "padding_constraints", {}) or {})
            self._infer = None
            self.ir_path = ir_path

        @property
        def size_divisibility(self) -> int:
            return self._size_divisibility

        @property
        def padding_constraints(self):
            return self._padding_constraints

        def output_shape(self):
            return self._shapes

        def _request(self):
            # one compiled model for every input size (OpenVINO's dynamic shapes; reshaping the
            # read IR to a static size crashed the 2026.4 CPU plugin)
            if self._infer is None:
                self._infer = self._core.compile_model(self._model, "CPU", self._config).create_infer_request()
            return self._infer

        def forward(self, x):
            x = x.detach().float().contiguous()
            req = self._request()
            req.infer({0: x.numpy()})
            return {name: torch.from_numpy(np.array(req.get_output_tensor(i).data)) for i, name in enumerate(self._names)}

    return OpenVINOBackbone


def OpenVINOBackbone(ir_path, *, like, precision: str = "f32", num_threads: int = 0):  # noqa: N802 (a class)
    """The exported backbone at ``ir_path`` as a Detectron-2 ``Backbone`` shaped ``like`` the original."""
    return _backbone_class()(ir_path, like=like, precision=precision, num_threads=num_threads)


def use_exported(predictor, model_dir: str | os.PathLike, *, precision: str = "f32", num_threads: int = 0):
    """Swap ``predictor.model.backbone`` for the export of ``model_dir`` (:func:`export_backbone`);
    returns the predictor. FileNotFoundError naming the file when there is no export."""
    predictor.model.backbone = OpenVINOBackbone(exported_backbone_path(model_dir), like=predictor.model.backbone,
                                                precision=precision, num_threads=num_threads)
    return predictor
