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

The inference precision is OpenVINO's ``f32`` (``detection.export.precision``): ``bf16`` is faster on
a CPU with bf16 units but moves the outputs by ~5 % of their range, beyond the match tolerance.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings
from pathlib import Path

__all__ = ["EXPORT_DIR", "BACKBONE_IR", "MATCH_TOLERANCE", "openvino_available", "exported_backbone_path",
           "example_hw", "export_backbone", "export_for_inference", "OpenVINOBackbone", "use_exported"]

#: the export's folder inside a model directory, and the backbone's IR file in it
EXPORT_DIR = "exported"
BACKBONE_IR = "backbone.xml"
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


def export_for_inference(model_dir: str | os.PathLike, rgb) -> Path:
    """Export a trained model folder's backbone (:func:`export_backbone`), traced at the input size
    its predictor gives ``rgb`` (a typical frame, (H, W, 3) uint8 RGB)."""
    from .inference import load_predictor

    predictor = load_predictor(model_dir, exported="never")
    return export_backbone(predictor.model, model_dir, example_hw=example_hw(predictor, rgb))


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
