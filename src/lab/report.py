"""The final ``report`` stage: ``reports/index.html``, one page linking every stage.

Each stage writes ``reports/metrics/NN_name.json`` with a ``machine`` entry (see
:func:`machine_info`); the index shows each report's headline metrics and the machine
they ran on. Self-contained HTML, no script, no CDN.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
from pathlib import Path
from typing import Any

from .io import flatten, write_text

__all__ = ["machine_info", "machine_line", "headline", "build_index", "STAGES"]

#: report stem -> (title, what the report shows, metric-key prefixes shown first on the index)
STAGES: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "00_synthesize_dataset1": ("Synthetic Dataset-1 (RGB-D)", "D435i-like RGB-D scenes with weights, key-points, depth noise",
                               ("n_images", "n_berries", "oracle_pcw", "s_per_image")),
    "00_synthesize_dataset2": ("Semi-synthetic Dataset-2", "pictures laid out from the real StrawDI annotations, three lights",
                               ("n_images", "n_berries_per_light", "n_pluckable", "n_unpluckable", "mean_brightness")),
    "01_calibration": ("Camera calibration (P2 Table 1)", "chessboard calibration against the true intrinsics",
                       ("rms_px", "relative_error", "corner_detection.rmse_px")),
    "02_dataset_conversion": ("Dataset conversion", "COCO splits, class counts, key-point visibility", ()),
    "03_detectron2_backbones": ("Detectron-2 backbones (P1 Table III)", "segmentation and key-point AP per backbone",
                                ("models.R50-FPN_dataset1.pluckable_kpt_AP50", "models.R50-FPN_dataset1.map50",
                                 "models.X101_dataset1.pluckable_kpt_AP50", "models.X101-FPN_dataset1.pluckable_kpt_AP50",
                                 "models.R50-FPN_dataset2.pluckable_kpt_AP50")),
    "04_weight_ablation": ("Weight estimation (P1 Fig. 3)", "PCW of Random Forest with/without PCA, baselines, punnets",
                           ("methods.rf_p1_pca.pcw@0.20.mean", "methods.rf_p1.pcw@0.20.mean", "pca_effect_pcw20", "methods.pointnet.pcw@0.20.mean", "oracle.pcw@0.20")),
    "05_localization_error": ("Localization error (P2 Table 2)", "vertical-plane hypothesis against RGB-D",
                              ("on_plane.plane_box_centre.mean_mm", "on_plane.rgbd_mask_median.mean_mm",
                               "on_plane_vs_p2", "off_plane.plane_box_centre.mean_mm",
                               "off_plane.rgbd_mask_median.mean_mm", "crossover_off_plane_mm",
                               "implied_pixel_noise_px.mean_px", "lab_detector.table2_row.mean_mm")),
    "06_sim_to_real": ("Sim-to-real (Dataset-2 models on real StrawDI pictures)",
                       "every Dataset-2 model on the real pictures beside its score on the renders",
                       ("skipped",)),
}


def machine_info() -> dict[str, Any]:
    """Where a result was measured: CPU, cores, memory, GPU (if any), key versions."""
    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": _cpu_name(),
        "cores": os.cpu_count(),
    }
    try:
        with open("/proc/meminfo") as fh:
            kb = int(fh.readline().split()[1])
        info["memory_gib"] = round(kb / 2**20, 1)
    except (OSError, ValueError, IndexError):
        pass
    try:
        import torch

        info["torch"] = torch.__version__
        info["gpu"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    except Exception:  # torch absent or its CUDA probe failed: CPU only
        info["gpu"] = None
    return info


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_line(info: dict | None = None) -> str:
    """One line naming the machine, e.g. for a report's header."""
    info = info or machine_info()
    gpu = info.get("gpu") or "no GPU"
    mem = f", {info['memory_gib']} GiB" if "memory_gib" in info else ""
    return f"{info.get('cpu')} ({info.get('cores')} cores{mem}), {gpu}, Python {info.get('python')}"


def headline(metrics: dict, *, prefer: tuple[str, ...] = (), limit: int = 8) -> list[tuple[str, Any]]:
    """Up to ``limit`` scalar metrics: keys starting with a ``prefer`` prefix first, in
    that order, then the rest (machine details left out, timings last)."""
    flat = flatten({k: v for k, v in metrics.items() if k not in ("machine",)})
    rows = [(k, v) for k, v in flat.items() if isinstance(v, (int, float)) and not isinstance(v, bool)]
    first = [r for p in prefer for r in rows if r[0].startswith(p)]
    first = list(dict.fromkeys(first))
    rest = [r for r in rows if r not in first]
    rest = [r for r in rest if not r[0].startswith("seconds")] + [r for r in rest if r[0].startswith("seconds")]
    return (first + rest)[:limit]


def _fmt(v: Any) -> str:
    """A metric as shown on the index (the template escapes it)."""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


TEMPLATES = Path(__file__).parent / "templates"


def _template(name: str):
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), autoescape=True,
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    return env.get_template(name)


def build_index(reports_dir: str | os.PathLike = "reports", *, out: str | os.PathLike | None = None) -> Path:
    """Write ``reports/index.html`` linking every stage report found, with its metrics
    (``templates/index.html.j2``, every value HTML-escaped)."""
    reports_dir = Path(reports_dir)
    out = Path(out) if out else reports_dir / "index.html"
    metrics_dir = reports_dir / "metrics"
    stems = sorted({p.stem for p in reports_dir.glob("*.html") if p.name != "index.html"} |
                   {p.stem for p in metrics_dir.glob("*.json")})
    sections = []
    for stem in stems:
        base = stem if stem in STAGES else next((s for s in STAGES if stem.startswith(s)), stem)
        title, what, prefer = STAGES.get(base, (stem, "", ()))
        if base not in STAGES and stem.startswith("03_detectron2_"):
            model = stem[len("03_detectron2_"):]
            title, what = f"Detectron-2 model {model}", "training losses, evaluation, picking-point errors, examples"
            prefer = ("table3.keypoints.pluckable", "table3.segm.pluckable", "benchmark")
        mfile = metrics_dir / f"{stem}.json"
        metrics = json.loads(mfile.read_text()) if mfile.is_file() else {}
        m = metrics.get("machine")
        machine = machine_line(m) if isinstance(m, dict) else (m if isinstance(m, str) and m else "not recorded")
        sections.append({
            "href": f"{stem}.html" if (reports_dir / f"{stem}.html").is_file() else None,
            "title": title, "what": what, "machine": machine,
            "rows": [(k, _fmt(v)) for k, v in headline(metrics, prefer=prefer)],
        })
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return write_text(out, _template("index.html.j2").render(sections=sections, built=now))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reports", default="reports", help="folder of stage reports (default reports)")
    parser.add_argument("--out", default=None, help="page to write (default REPORTS/index.html)")


def main(args: argparse.Namespace) -> int:
    path = build_index(args.reports, out=args.out)
    print(f"wrote {path}")
    return 0
