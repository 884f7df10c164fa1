"""The final ``report`` stage: ``reports/index.html``, one page linking every stage.

The page opens with one table, *paper vs lab* (:func:`paper_vs_lab`): every published
figure of :mod:`lab.papers` the lab reproduces, beside the lab's figure for the same work
read from ``reports/metrics/*.json``, the inputs it used, the difference and a link to its
report; a figure the lab did not produce reads "not run" with the reason, never a number.
Under it: the machines (CPU, ISA), the commit, the date and what was skipped and why
(:func:`skipped_work`). Then each report's headline metrics. Each stage writes
``reports/metrics/NN_name.json`` with a ``machine`` entry (see :func:`machine_info`).
Self-contained HTML, no script, no CDN.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import json
import os
import platform
import re
import subprocess
from pathlib import Path
from typing import Any

from .io import flatten, write_text

__all__ = ["machine_info", "machine_line", "machine_isa", "headline", "paper_vs_lab", "skipped_work",
           "declared_models", "build_index", "weight_noise_sweep_rows", "data_efficiency_rows", "write_plot_csv",
           "STAGES"]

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
        "isa": platform.machine(),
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


_ISAS = ("x86_64", "amd64", "aarch64", "arm64", "ppc64le", "s390x", "riscv64", "i686")


def machine_isa(info: dict) -> str:
    """The instruction set a ``machine`` entry ran on (``isa``, else read from ``platform``).

    >>> machine_isa({"platform": "Linux-6.1-x86_64-with-glibc2.36"})
    'x86_64'
    """
    if info.get("isa"):
        return str(info["isa"])
    found = [a for a in _ISAS if a in str(info.get("platform", ""))]
    return found[0] if found else "unknown ISA"


def _get(d: Any, *keys: str) -> Any:
    """``d[k0][k1]...`` or None (metric keys hold dots, e.g. ``pcw@0.20``, so no dotted paths)."""
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def declared_models(detection: dict | None) -> list[str] | None:
    """The model names ``params.yaml``'s ``detection`` section trains (``models`` and ``chain``),
    or None when it is not given.

    >>> declared_models({"models": {"R50-FPN_dataset1": {}}, "chain": {"R50-FPN_dataset2": {}}})
    ['R50-FPN_dataset1', 'R50-FPN_dataset2']
    """
    if not isinstance(detection, dict):
        return None
    return [*(detection.get("models") or {}), *(detection.get("chain") or {})]


_DATASETS = {"dataset1": "Dataset-1", "dataset2": "Dataset-2"}
_RENDERS = {"dataset1": "renders (synthetic Dataset-1), annotated test split",
            "dataset2": "renders (semi-synthetic Dataset-2), annotated test split"}
_P1_PICTURES = "P1: real pictures of its own data set"


def _inputs_label(inputs: Any, *, source: str = "renders") -> str:
    """What a lab figure was computed from, in words: camera only / annotated, on renders."""
    names = [str(i) for i in inputs] if isinstance(inputs, (list, tuple)) else []
    if any(n.startswith(("annotated", "truth")) for n in names):
        kind = "annotated masks" if any(n == "annotated_mask" for n in names) else "annotated truth"
    elif any(n.startswith("detector") for n in names):
        kind = "camera only (the lab's detector)"
    else:
        kind = ", ".join(names) or "camera only"
    return f"{source}, {kind}"


def _papers():
    """:mod:`lab.papers`, imported by name. ``report.py`` runs in every stage (the machine stamp of
    :func:`machine_info`), but only the ``report`` stage's index reads the published figures: a
    static import would make ``papers.py`` a dep of stages that never read it (``lab.deps``). The
    ``report`` stage itself must list ``src/lab/papers.py`` in dvc.yaml."""
    return importlib.import_module("lab.papers")


def paper_vs_lab(metrics: dict[str, dict], *, models: list[str] | None = None,
                 reports: set[str] | frozenset[str] = frozenset()) -> list[dict[str, Any]]:
    """The *paper vs lab* rows: one per published figure of :mod:`lab.papers` the lab sets
    out to reproduce.

    ``metrics`` maps a report stem (``03_detectron2_R50-FPN_dataset1``) to its metrics JSON;
    ``models`` the detection models the pipeline trains (None: every model with metrics);
    ``reports`` the stems whose HTML report exists (the link). Each row: ``paper``, ``figure``
    (what and unit), ``published`` (the paper's number), ``lab`` (the lab's number, or None),
    ``why`` (when ``lab`` is None: "not run" and the reason), ``inputs`` (what the lab's
    figure used), ``same`` (like for like, or how not), ``difference`` (lab - published, or
    None), ``digits``, ``href`` (report file or None).
    """
    papers = _papers()
    rows: list[dict[str, Any]] = []

    def add(paper, figure, published, stem, keys, *, inputs, same, digits=2, why_missing=None, scale=1.0):
        m = metrics.get(stem)
        value, why = None, None
        if why_missing:
            why = why_missing
        elif m is None:
            why = f"stage not run: no reports/metrics/{stem}.json"
        elif m.get("skipped") is True:
            why = f"skipped: {m.get('reason') or 'no reason recorded'}"
        else:
            raw = _get(m, *keys)
            value = _number(raw)
            value = None if value is None else value * scale
            if value is None:
                parent = _get(m, *keys[:-1]) if len(keys) > 1 else m
                what = ("missing" if not isinstance(parent, dict) or keys[-1] not in parent
                        else "null" if raw is None else f"not a number ({raw!r})")
                why = f"{'.'.join(keys)} is {what} in {stem}.json"
        rows.append({
            "paper": paper, "figure": figure, "published": float(published), "lab": value,
            "why": None if value is not None else why, "inputs": inputs, "same": same, "digits": digits,
            "difference": None if value is None else value - float(published),
            "href": f"{stem}.html" if stem in reports else None, "stem": stem,
        })

    # P1 Table III: pluckable segm / key-point AP50 per data set and backbone, as the table labels them
    have = set(models) if models is not None else {s[len("03_detectron2_"):] for s in metrics
                                                   if s.startswith("03_detectron2_")}
    pairs = []
    for dataset, backbones in papers.P1_TABLE3.items():
        for backbone in backbones:
            pairs.append((dataset, backbone, f"{backbone}_{dataset}", None))
            if dataset == "dataset1" and backbone == "X101":
                # P1's text (Sec. V-B) names the same figures X101-FPN: the lab's X101-FPN beside them
                pairs.append((dataset, backbone, "X101-FPN_dataset1", "P1's text (Sec. V-B) calls this X101-FPN"))
    for dataset, backbone, model, alias in pairs:
        cells = papers.P1_TABLE3[dataset][backbone]
        for task, key, label in (("segm", "segm_pluckable", "segm"), ("keypoints", "kp_pluckable", "key-point")):
            why = None
            if model not in have:
                why = (f"not run: {model} is not trained by the default profile "
                       f"(not in params.yaml detection.models / detection.chain)" if models is not None
                       else f"not run: no reports/metrics/03_detectron2_{model}.json")
            same = f"{_P1_PICTURES}; lab: renders" + (f"; {alias}" if alias else "")
            add(f"P1 Table III, {_DATASETS[dataset]}, {backbone}",
                f"{label} AP50, pluckable (%) - lab {model}", cells[key][0], f"03_detectron2_{model}",
                ("table3", task, "pluckable", "AP50"), inputs=_RENDERS[dataset], same=same, why_missing=why)

    # P1 Fig. 3: PCW of the weight estimators, on annotated masks and end to end (the lab's detector)
    w = metrics.get("04_weight_ablation") or {}
    for method, by_tol in papers.P1_WEIGHT_PCW.items():
        if method not in (w.get("methods") or {}) and method != "rf_p1_pca":
            continue
        for tol, published in sorted(by_tol.items(), reverse=True):
            key = f"pcw@{tol:.2f}"
            add("P1 Fig. 3", f"PCW@{tol:g} {method}, annotated masks (%)", published,
                "04_weight_ablation", ("methods", method, key, "mean"),
                inputs=_inputs_label(_get(w, "inputs", method)),
                same="P1: real berries, weighed; lab: renders with true weights")
            add("P1 Fig. 3", f"PCW@{tol:g} {method}, end to end (%)", published,
                "04_weight_ablation", ("end_to_end", method, key),
                inputs=_inputs_label(_get(w, "end_to_end", method, "inputs") or ["detector_mask"]),
                same="P1: real berries, weighed; lab: renders, the lab's detector masks")

    # P2 Table 1: calibration reprojection error
    cal = metrics.get("01_calibration") or {}
    src = cal.get("source")
    add("P2 Table 1", "calibration RMS reprojection error (px)",
        papers.P2_TABLE1_CALIBRATION["mean_reprojection_error_px"], "01_calibration", ("rms_px",),
        inputs=f"{'renders' if src in (None, 'synthetic') else 'real pictures'} of a chessboard (camera only)",
        same="P2: 25 photos of a 9x6 board; lab: " + ("25 rendered views" if src in (None, "synthetic") else str(src)),
        digits=3)

    # P2 Table 2: localization error of the vertical-plane hypothesis
    loc_rows = (
        (("on_plane", "plane_box_centre", "mean_mm"), "vertical plane, box centre, berries on the plane",
         "renders, detector-sized pixel noise"),
        (("table2", "lab_detector", "mean_mm"), "vertical plane, the lab's detector error",
         "renders, camera only (the lab's detector error)"),
        (("table2", "implied_noise", "mean_mm"), "vertical plane, pixel noise fitted to P2's mean",
         "renders, pixel noise fitted to 4.23 mm (not an independent check)"),
    )
    for keys, what, inputs in loc_rows:
        add("P2 Table 2", f"localization error, mean (mm) - {what}",
            papers.P2_TABLE2_LOCALIZATION_MM["mean"], "05_localization_error", keys, inputs=inputs,
            same="P2: 50 real berries; lab: simulated berries at P2's distances and angles")

    # P2 Table 4: the arm's mean positioning error (the plane hypothesis plus the arm's error)
    add("P2 Table 4", "mean positioning error of the arm (mm) - vertical plane, box centre",
        papers.P2_TABLE4_ROBOT_MM["mean_positioning_error"], "05_localization_error",
        ("on_plane", "plane_box_centre", "arm_mean_mm"), inputs="renders, detector-sized pixel noise, simulated arm",
        same="P2: a UR5e on 50 real berries; lab: a simulated arm error")

    # P2 Table 3: detector precision / recall / mAP50 (the model the robot serves, else R50-FPN_dataset1)
    served = _get(metrics.get("03_detectron2_backbones") or {}, "serve_benchmark", "model")
    model = served if isinstance(served, str) else "R50-FPN_dataset1"
    for key, keys, scale in (("precision", ("p2", "all", "pluckable_precision"), 1.0),
                             ("recall", ("p2", "all", "pluckable_recall"), 1.0),
                             ("map50", ("p2", "all", "map50"), 0.01)):
        why = None if model in have else f"not run: {model} is not trained"
        add("P2 Table 3", f"detector {key}{', pluckable' if key != 'map50' else ''} - lab {model}",
            papers.P2_TABLE3_DETECTOR[key], f"03_detectron2_{model}", keys, inputs=_RENDERS["dataset1"],
            same="P2: its own detector and pictures; lab: Mask R-CNN on renders", digits=3, why_missing=why,
            scale=scale)

    # P2 Table 5: the detector under three lights (%), beside the Dataset-2 model of the served backbone
    backbone = model.rsplit("_", 1)[0]
    model2 = f"{backbone}_dataset2" if f"{backbone}_dataset2" in have else "R50-FPN_dataset2"
    for light, cells in papers.P2_TABLE5_ILLUMINATION_PCT.items():
        for key in ("precision", "recall"):
            why = None if model2 in have else f"not run: {model2} is not trained"
            add("P2 Table 5", f"detector {key} (%), {light} light - lab {model2}", cells[key],
                f"03_detectron2_{model2}", ("p2", "illumination", light, f"pluckable_{key}"),
                inputs=_RENDERS["dataset2"] + f", {light} light", same="P2: real pictures under three lights; "
                "lab: Dataset-2 renders under three lights", digits=1, why_missing=why, scale=100.0)
    return rows


def skipped_work(metrics: dict[str, dict], *, models: list[str] | None = None) -> list[tuple[str, str]]:
    """What the pipeline skipped and why, as ``(where, reason)``: every entry of a metrics
    file marked ``skipped: true`` (with its ``reason`` and ``how_to_enable``) or holding a
    ``skipped`` reason string, and the P1 backbones the declared ``models`` leave out.

    >>> skipped_work({"06_x": {"skipped": True, "reason": "no pictures", "curve": {"skipped": "no time"}}})
    [('06_x', 'no pictures'), ('06_x: curve', 'no time')]
    """
    papers = _papers()
    out: list[tuple[str, str]] = []

    def walk(stem: str, d: Any, path: tuple[str, ...]) -> None:
        if not isinstance(d, dict):
            return
        flag = d.get("skipped")
        where = stem + (": " + ".".join(path) if path else "")
        if flag is True:
            reason = str(d.get("reason") or "no reason recorded")
            if d.get("how_to_enable"):
                reason += f" (to run it: {d['how_to_enable']})"
            out.append((where, reason))
        elif isinstance(flag, str) and flag:
            out.append((where, flag))
        for k, v in d.items():
            if k != "machine":
                walk(stem, v, (*path, str(k)))

    for stem in sorted(metrics):
        if stem != "03_detectron2_backbones":  # the summary repeats each model's own entries
            walk(stem, metrics[stem], ())
    if models is not None:
        for dataset, backbones in papers.P1_TABLE3.items():
            for backbone in backbones:
                if f"{backbone}_{dataset}" not in models:
                    out.append((f"{backbone}_{dataset}", f"P1's {backbone} on {_DATASETS[dataset]} is not trained "
                                "by the default profile (params.yaml detection.models / detection.chain)"))
    return out


def _fmt_fixed(v: float | None, digits: int, *, sign: bool = False) -> str:
    if v is None:
        return ""
    return f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}"


def _git_commit() -> str:
    try:
        sha = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True,
                             check=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, timeout=10).stdout.strip()
        return sha + (" (with uncommitted changes)" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "not a git checkout"


# --- the CSVs behind the dvc.yaml plots (Vega reads a "." in a field name as a nested
# field, so the columns say pcw20, not pcw@0.20) ---------------------------------------------

def _pcw_column(key: str) -> str:
    """``pcw@0.20`` -> ``pcw20``; other keys unchanged."""
    return "pcw" + f"{round(float(key[4:]) * 100):02d}" if key.startswith("pcw@") else key


def weight_noise_sweep_rows(sweep: dict, *, variable: str = "keypoint_px") -> list[dict[str, Any]]:
    """Rows of the weight noise sweep (``04_weight_ablation.json``'s ``noise_sweep``) for a DVC
    plot: one per setting of ``variable`` (``keypoint_px`` or ``mask_px``, pixels), sorted, with
    the mean PCW (%) of the solid of revolution (``revolution_pcw20``...) and of its Random Forest
    correction (``revolution_rf_pcw20``...).

    >>> s = {"keypoint_px": {"2": {"pcw@0.20": {"mean": 80.0}}, "0": {"pcw@0.20": {"mean": 90.0}}},
    ...      "revolution_rf": {"keypoint_px": {"0": {"pcw@0.20": {"mean": 95.0}}}}}
    >>> weight_noise_sweep_rows(s)
    [{'keypoint_px': 0.0, 'revolution_pcw20': 90.0, 'revolution_rf_pcw20': 95.0}, {'keypoint_px': 2.0, 'revolution_pcw20': 80.0}]
    """
    rows: dict[float, dict[str, Any]] = {}
    for method, per in (("revolution", sweep.get(variable)), ("revolution_rf", _get(sweep, "revolution_rf", variable))):
        for level, summary in (per or {}).items():
            row = rows.setdefault(float(level), {variable: float(level)})
            for key, stat in (summary or {}).items():
                mean = _number(stat.get("mean")) if isinstance(stat, dict) else _number(stat)
                if key.startswith("pcw@") and mean is not None:
                    row[f"{method}_{_pcw_column(key)}"] = mean
    return [rows[k] for k in sorted(rows)]


def data_efficiency_rows(curve: dict, *, metric: str = "box_map50") -> list[dict[str, Any]]:
    """Rows of the data-efficiency curve (``06_sim_to_real.json``'s ``curve``) for a DVC plot:
    one per N real training pictures (``all`` at ``n_train_images``), a column per backbone and
    start (``R50-FPN_scratch``, ``R50-FPN_from_renders``, ``R50-FPN_renders_only`` at N = 0)
    holding ``metric``; empty when the curve was skipped.

    >>> c = {"n_train_images": 50, "models": {"R50-FPN": {"renders_only": {"0": {"box_map50": 20.0}},
    ...      "scratch": {"10": {"box_map50": 30.0}, "all": {"box_map50": 60.0}}}}}
    >>> data_efficiency_rows(c)
    [{'n_real_pictures': 0, 'R50-FPN_renders_only': 20.0}, {'n_real_pictures': 10, 'R50-FPN_scratch': 30.0}, {'n_real_pictures': 50, 'R50-FPN_scratch': 60.0}]
    >>> data_efficiency_rows({"skipped": True, "reason": "no real pictures"})
    []
    """
    if not isinstance(curve, dict) or curve.get("skipped"):
        return []
    n_all = int(curve.get("n_train_images") or 0)
    rows: dict[int, dict[str, Any]] = {}
    for backbone, per in (curve.get("models") or {}).items():
        for start, points in (per or {}).items():
            for n, scores in (points or {}).items():
                x = n_all if n == "all" else int(n)
                value = _number(scores.get(metric)) if isinstance(scores, dict) else None
                if value is not None:
                    rows.setdefault(x, {"n_real_pictures": x})[f"{backbone}_{start}"] = value
    return [rows[k] for k in sorted(rows)]


def write_plot_csv(path: str | os.PathLike, rows: list[dict[str, Any]], *, x: str) -> Path:
    """Write ``rows`` as a CSV for ``dvc plots``: ``x`` first, then every other column met (in
    order of appearance), a missing value left empty; a header alone when there are no rows."""
    import csv
    import io as _io

    columns = [x, *dict.fromkeys(k for r in rows for k in r if k != x)]
    buf = _io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return write_text(path, buf.getvalue())


TEMPLATES = Path(__file__).parent / "templates"


def _template(name: str):
    import jinja2

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), autoescape=True,
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    return env.get_template(name)


def build_index(reports_dir: str | os.PathLike = "reports", *, out: str | os.PathLike | None = None,
                models: list[str] | None = None, commit: str | None = None) -> Path:
    """Write ``reports/index.html``: the *paper vs lab* table (:func:`paper_vs_lab`), the
    machines, commit, date and skipped work under it, then every stage report found with its
    headline metrics (``templates/index.html.j2``, every value HTML-escaped). ``models``: the
    detection models the pipeline trains (see :func:`declared_models`); ``commit`` defaults
    to the checkout's ``git rev-parse HEAD``."""
    reports_dir = Path(reports_dir)
    out = Path(out) if out else reports_dir / "index.html"
    metrics_dir = reports_dir / "metrics"
    html_stems = {p.stem for p in reports_dir.glob("*.html") if p.name != "index.html"}
    stems = sorted(html_stems | {p.stem for p in metrics_dir.glob("*.json")})
    all_metrics: dict[str, dict] = {}
    sections = []
    machines: dict[tuple[str, str], list[str]] = {}
    for stem in stems:
        base = stem if stem in STAGES else next((s for s in STAGES if stem.startswith(s)), stem)
        title, what, prefer = STAGES.get(base, (stem, "", ()))
        if base not in STAGES and stem.startswith("03_detectron2_"):
            model = stem[len("03_detectron2_"):]
            title, what = f"Detectron-2 model {model}", "training losses, evaluation, picking-point errors, examples"
            prefer = ("table3.keypoints.pluckable", "table3.segm.pluckable", "benchmark")
        mfile = metrics_dir / f"{stem}.json"
        metrics = json.loads(mfile.read_text()) if mfile.is_file() else {}
        model = stem[len("03_detectron2_"):] if stem.startswith("03_detectron2_") else None
        stale = (models is not None and model not in (None, "backbones", *models)
                 and not (isinstance(metrics, dict) and metrics.get("skipped") is True))
        if mfile.is_file() and isinstance(metrics, dict) and not stale:
            # a model the pipeline no longer trains (a metrics file left from an older run) is left out
            all_metrics[stem] = metrics
        m = metrics.get("machine")
        machine = machine_line(m) if isinstance(m, dict) else (m if isinstance(m, str) and m else "not recorded")
        if isinstance(m, dict) and stem in all_metrics:
            machines.setdefault((machine, machine_isa(m)), []).append(stem)
        sections.append({
            "href": f"{stem}.html" if stem in html_stems else None,
            "title": title, "what": what, "machine": machine,
            "rows": [(k, _fmt(v)) for k, v in headline(metrics, prefer=prefer)],
        })
    headline_rows = []
    for r in paper_vs_lab(all_metrics, models=models, reports=html_stems):
        headline_rows.append({**r, "published_text": f"{r['published']:g}",
                              "lab_text": _fmt_fixed(r["lab"], r["digits"]),
                              "difference_text": _fmt_fixed(r["difference"], r["digits"], sign=True)})
    unpublished = sorted(s[len("03_detectron2_"):] for s in all_metrics
                         if s.startswith("03_detectron2_") and s != "03_detectron2_backbones"
                         and s not in {r["stem"] for r in headline_rows if "Table III" in r["paper"]}
                         and (models is None or s[len("03_detectron2_"):] in models))
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    page = _template("index.html.j2").render(
        sections=sections, built=now, headline=headline_rows, commit=commit or _git_commit(),
        machines=[{"line": line, "isa": isa, "stems": st} for (line, isa), st in machines.items()],
        skipped=skipped_work(all_metrics, models=models), unpublished=unpublished)
    return write_text(out, page)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reports", default="reports", help="folder of stage reports (default reports)")
    parser.add_argument("--out", default=None, help="page to write (default REPORTS/index.html)")


def _declared_models_of(params_file: Path) -> list[str] | None:
    """The detection models ``params_file`` trains (:func:`declared_models`), None without it."""
    if not params_file.is_file():
        return None
    import yaml

    return declared_models((yaml.safe_load(params_file.read_text()) or {}).get("detection"))


def main(args: argparse.Namespace) -> int:
    # run from the project root (as dvc repro does); without params.yaml every model with metrics counts
    path = build_index(args.reports, out=args.out, models=_declared_models_of(Path("params.yaml")))
    print(f"wrote {path}")
    return 0
