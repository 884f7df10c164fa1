"""The whole DAG, end to end, in the test profile (params.test.yaml) on a copy of the project."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

COPY = ["dvc.yaml", ".dvcignore", "params.yaml", "notebooks", "src", "templates", "data/raw", "configs", "robot"]


def deep_update(base: dict, override: dict) -> dict:
    out = dict(base)
    for k, v in override.items():
        out[k] = deep_update(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def test_deep_update_replaces_leaves_only():
    assert deep_update({"a": {"b": 1, "c": 2}, "d": 3}, {"a": {"b": 5}}) == {"a": {"b": 5, "c": 2}, "d": 3}


@pytest.fixture(scope="module")
def dag_copy(tmp_path_factory, project_root):
    root = tmp_path_factory.mktemp("lab")
    for name in COPY:
        src = project_root / name
        if src.is_dir():
            shutil.copytree(src, root / name, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
        elif src.exists():
            shutil.copy2(src, root / name)
    params = yaml.safe_load((project_root / "params.yaml").read_text())
    test = yaml.safe_load((project_root / "params.test.yaml").read_text()) or {}
    (root / "params.yaml").write_text(yaml.safe_dump(deep_update(params, test), sort_keys=False))
    (root / ".dvc").mkdir()
    shutil.copy2(project_root / ".dvc" / "config", root / ".dvc" / "config")
    assert _dvc(root, "config", "core.no_scm", "true").returncode == 0
    return root


def _dvc(root: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "LAB_ROOT": str(root), "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    return subprocess.run([sys.executable, "-m", "dvc", *args], cwd=root, env=env, capture_output=True, text=True)


@pytest.mark.slow
def test_dvc_repro_builds_every_report_then_does_nothing(dag_copy):
    first = _dvc(dag_copy, "repro")
    assert first.returncode == 0, first.stdout[-4000:] + first.stderr[-4000:]
    stages = yaml.safe_load((dag_copy / "dvc.yaml").read_text())["stages"]
    html = sorted(p.name for p in (dag_copy / "reports").glob("*.html"))
    assert "index.html" in html and "01_calibration.html" in html
    for p in (dag_copy / "reports" / "metrics").glob("*.json"):
        assert p.stem + ".html" in html or p.stem.startswith("03_"), f"metrics without a report: {p.name}"
    index = (dag_copy / "reports" / "index.html").read_text()
    for name in html:
        if name != "index.html" and not name.startswith("03_detectron2_") or name == "03_detectron2_backbones.html":
            assert f'href="{name}"' in index
    assert len(stages) >= 2
    # every file a stage wrote is one of its declared outs (dvc.lock holds them resolved)
    lock = yaml.safe_load((dag_copy / "dvc.lock").read_text())["stages"]
    declared = [o["path"] for st in lock.values() for o in st.get("outs", [])]
    written = [p.relative_to(dag_copy).as_posix() for top in ("data", "reports") for p in (dag_copy / top).rglob("*")
               if p.is_file() and not p.relative_to(dag_copy).as_posix().startswith(("data/raw/", "reports/README"))
               and "__pycache__" not in p.parts]
    undeclared = [w for w in written if not any(w == d or w.startswith(d.rstrip("/") + "/") for d in declared)]
    assert not undeclared, f"written by a stage but not declared in dvc.yaml: {undeclared[:10]}"
    second = _dvc(dag_copy, "repro")
    assert second.returncode == 0, second.stderr
    assert "Data and pipelines are up to date" in second.stdout + second.stderr


@pytest.mark.slow
def test_a_real_root_runs_stage_06_to_the_end(dag_copy):
    """Issue 28: the DAG above, then ``convert.sdi_root`` set to a StrawDI_Db1 root in the real layout (1008 x 756
    pictures, label PNGs, imanlab JSONs; train / val / test) and ``dvc repro`` again: the conversion and stage 06
    rerun and finish (the real-picture models of both backbones, the data-efficiency curve, the photo statistics
    on converted category ids), no render-trained stage reruns, and the metrics hold per backbone, start and N
    the curve's scores with the val-chosen threshold, the split used and the pictures dropped for overlap."""
    import json

    from _datasets_fixtures import make_strawdi_root

    assert (dag_copy / "dvc.lock").is_file(), "runs after test_dvc_repro_builds_every_report_then_does_nothing"
    root = make_strawdi_root(dag_copy.parent / "StrawDI_Db1", per_split={"train": 4, "val": 2, "test": 3},
                             zipped=(), w=1008, h=756)
    params = yaml.safe_load((dag_copy / "params.yaml").read_text())
    params["convert"]["sdi_root"] = str(root)
    (dag_copy / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = _dvc(dag_copy, "status")
    assert "detection@" not in status.stdout and "detection_chain@" not in status.stdout, status.stdout
    run = _dvc(dag_copy, "repro")
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-4000:]
    assert "Running stage 'sim_to_real'" in run.stdout and "Running stage 'detection@" not in run.stdout
    m = json.loads((dag_copy / "reports" / "metrics" / "06_sim_to_real.json").read_text())
    assert m["skipped"] is False and m["split"] == "test" and m["n_dropped_overlap"] == len(m["dropped"])
    curve = m["curve"]
    assert curve["skipped"] is False and set(curve["models"]) == set(params["sim2real"]["curve"]["backbones"])
    for backbone, per in curve["models"].items():
        assert set(per) == {"renders_only", "scratch", "from_renders"} and set(per["scratch"]) == {"all"} | {
            str(n) for n in params["sim2real"]["curve"]["sizes"] if n < 4}
        for point in (p for pts in per.values() for p in pts.values()):
            assert {"box_map50", "segm.pluckable.AP50", "keypoints.pluckable.AP50", "p2.precision", "p2.recall",
                    "p2.threshold", "picking.median_px"} <= set(point), backbone
    assert set(m["real_models"]) == set(params["sim2real"]["models"])
    for name, rm in m["real_models"].items():
        assert not rm.get("skipped") and rm["split"] == "test" and rm["n_train_images"] == 4, name
        saved = json.loads((dag_copy / "reports" / "metrics" / f"03_detectron2_{name}.json").read_text())
        assert saved["operating_point"]["split"] and "threshold" in saved["p2_operating"], name
    assert m["real_photo_statistics"]["measured"] is True
    assert m["real_part_time"]["measured_s"] > 0
    assert (dag_copy / "reports" / "06_sim_to_real.html").is_file()
