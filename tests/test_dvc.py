"""dvc.yaml cannot lie: each stage depends on the code it runs, its outs come from params.yaml,
its params are listed key by key, and every plot is declared once."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from lab import deps
from lab.__main__ import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
DVC = yaml.safe_load((ROOT / "dvc.yaml").read_text())
PARAMS = yaml.safe_load((ROOT / "params.yaml").read_text())
#: a foreach stage (detection: one per trained model) is checked through its template (``do``)
STAGES = {name: stage.get("do", stage) for name, stage in DVC["stages"].items()}


def _paths(entries) -> list[str]:
    """deps / outs / metrics / plots entries (strings or {path: options}) -> paths."""
    out = []
    for e in entries or []:
        out.extend([e] if isinstance(e, str) else list(e))
    return out


def _stage_code(stage: dict) -> set[str]:
    """The src/lab files a stage's command runs."""
    cmd = " ".join(stage["cmd"].split())
    words = cmd.split()
    assert words[:3] == ["python", "-m", "lab"], f"not a lab command: {cmd}"
    if words[3] == "run-notebook":
        files = deps.notebook_closure(ROOT / words[4], src_root=ROOT / "src")
        files |= deps.import_closure([COMMANDS["run-notebook"][0]], src_root=ROOT / "src")
    else:
        files = deps.import_closure([COMMANDS[words[3]][0], "lab.__main__"], src_root=ROOT / "src")
    return {f.relative_to(ROOT).as_posix() for f in files}


@pytest.mark.parametrize("name", sorted(STAGES))
def test_stage_depends_on_every_module_it_imports(name):
    stage = STAGES[name]
    listed = _paths(stage.get("deps"))
    missing = sorted(f for f in _stage_code(stage) if not deps.covered(f, listed))
    assert not missing, f"stage {name}: imports {missing} but dvc.yaml does not list them as deps"


@pytest.mark.parametrize("name", sorted(s for s in STAGES if "run-notebook" in STAGES[s]["cmd"]))
def test_notebook_stage_depends_on_its_runner_and_notebook(name):
    stage = STAGES[name]
    listed = _paths(stage.get("deps"))
    notebook = stage["cmd"].split()[4]
    for f in (notebook, *deps.RUNNER):
        assert deps.covered(f, listed), f"stage {name}: {f} is not a dep"


def test_the_closure_finds_lazy_and_relative_imports(tmp_path):
    pkg = tmp_path / "lab"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .sub import b\n")
    (pkg / "sub" / "__init__.py").write_text("from . import c\n")
    (pkg / "sub" / "b.py").write_text("import numpy\n")
    (pkg / "sub" / "c.py").write_text("")
    (pkg / "unused.py").write_text("")
    got = {f.relative_to(tmp_path).as_posix() for f in deps.import_closure(["lab.a"], src_root=tmp_path)}
    assert got == {"lab/__init__.py", "lab/a.py", "lab/sub/__init__.py", "lab/sub/b.py", "lab/sub/c.py"}


def test_covered_by_a_folder_dep():
    assert deps.covered("src/lab/weight/features.py", ["src/lab/weight"])
    assert not deps.covered("src/lab/weights.py", ["src/lab/weight"])


def _leaf_keys(d: dict, prefix: str = "") -> set[str]:
    out = set()
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.add(key)
        if isinstance(v, dict):
            out |= _leaf_keys(v, key + ".")
    return out


def test_params_listed_exist_and_profiles_are_listed_one_by_one():
    known = _leaf_keys(PARAMS)
    for name, stage in STAGES.items():
        for p in stage.get("params", []):
            for key in [p] if isinstance(p, str) else [k for f in p.values() for k in f]:
                key = _resolve(key)
                assert key in known, f"stage {name}: params key {key!r} is not in params.yaml"
                # a whole dict of alternatives would rerun every stage when one alternative changes
                assert key != "detection.profiles", f"stage {name}: list detection.profiles.<profile>, not all of them"


def test_outs_that_params_name_are_templated_from_params():
    """An out whose path is a params value must be written as ${section.key}, so that
    `-S section.key=elsewhere` moves the declared out along with what the notebook writes."""
    text = (ROOT / "dvc.yaml").read_text()
    for section, values in PARAMS.items():
        for key, value in values.items():
            if isinstance(value, str) and ("/" in value) and (key.endswith(("out_dir", "metrics", "plots", "plots_dir"))
                                                               or key.startswith("out_")):
                assert not re.search(rf"^\s*- {re.escape(value)}:?\s*$", text, re.M), (
                    f"dvc.yaml writes the literal {value!r}; use ${{{section}.{key}}}")
                assert f"${{{section}.{key}}}" in text, f"dvc.yaml does not declare ${{{section}.{key}}} as an out"


def test_every_plot_is_declared_once():
    ids = [k for entry in DVC.get("plots", []) for k in (entry if isinstance(entry, dict) else {entry: None})]
    assert len(ids) == len(set(ids)), f"plots declared more than once: {sorted(i for i in ids if ids.count(i) > 1)}"


def _resolve(text: str) -> str:
    """${section.key} -> its params.yaml value (the way DVC interpolates dvc.yaml)."""
    def value(m):
        v = PARAMS
        for part in m.group(1).split("."):
            v = v[part]
        return str(v)
    return re.sub(r"\$\{([\w.]+)\}", value, text)


@pytest.mark.parametrize("name", sorted(s for s in STAGES if "--section" in STAGES[s]["cmd"]))
def test_every_key_a_notebook_receives_is_tracked(name):
    """The notebook gets its whole section: a key it receives but dvc.yaml does not list would
    change a result without rerunning the stage."""
    stage = STAGES[name]
    section = stage["cmd"].split("--section")[1].split()[0]
    if "part summary" in " ".join(stage["cmd"].split()):
        return  # the summary reads the per-model metrics files, which are its deps
    listed = {_resolve(p) for p in stage.get("params", []) if isinstance(p, str)}
    for key, value in PARAMS[section].items():
        full = f"{section}.{key}"
        if full in listed:
            continue
        if full in ("detection.models", "detection.chain") and "foreach" in DVC["stages"][name]:
            continue  # the lists the stages are made from: each stage gets its own model through -p
        if isinstance(value, dict):  # listed key by key below it, e.g. detection.profiles.cpu
            chosen = PARAMS[section].get("profile") if key == "profiles" else None
            assert f"{full}.{chosen}" in listed, f"stage {name}: {full} (or the part it reads) is not in its params"
        else:
            pytest.fail(f"stage {name}: receives {full} but dvc.yaml does not list it")


def test_model_folders_a_stage_reads_are_trained_by_the_pipeline():
    """A stage that depends on a model folder (sim-to-real, the summary's serve benchmark) names one
    that ``detection.models`` trains: a folder no stage writes would stop ``dvc repro``."""
    models = {**PARAMS["detection"]["models"], **PARAMS["detection"]["chain"]}
    trained = {f"{PARAMS['detection']['models_dir']}/{name}" for name in models}
    for name, stage in STAGES.items():
        if "foreach" in DVC["stages"][name]:
            continue
        for dep in _paths(stage.get("deps")):
            path = _resolve(dep)
            if path.startswith(PARAMS["detection"]["models_dir"] + "/"):
                assert path.split("/inference")[0] in trained, f"stage {name}: depends on {path}, which no stage trains"
            stem = Path(path).stem
            if Path(path).parent.as_posix() == PARAMS["detection"]["metrics_dir"] and stem.startswith("03_detectron2_"):
                model = stem.removeprefix("03_detectron2_")
                assert model == "backbones" or model in models or model in PARAMS["sim2real"]["models"], (
                    f"stage {name}: depends on {path}, which no stage writes")
    for entry in DVC.get("plots", []):
        for spec in (entry.values() if isinstance(entry, dict) else []):
            for path in (spec or {}).get("y", {}) if isinstance(spec, dict) else []:
                if path.startswith(PARAMS["detection"]["models_dir"] + "/"):
                    assert "/".join(path.split("/")[:3]) in trained, f"plot reads {path}, which no stage trains"
    for bb in PARAMS["sim2real"]["backbones"]:
        assert f"{bb}_{PARAMS['sim2real']['renders_dataset']}" in models


def test_the_chain_runs_after_the_model_it_starts_from():
    """Each detection_chain stage depends on the folder of the model it starts from, which an earlier
    stage trains (issue 28: Dataset-1 -> Dataset-2 -> real)."""
    stage = DVC["stages"]["detection_chain"]
    assert stage["foreach"] == "${detection.chain}"
    assert "${detection.models_dir}/${item.backbone}_${item.init}" in stage["do"]["deps"]
    assert "-p init ${item.init}" in " ".join(stage["do"]["cmd"].split())
    known = set(PARAMS["detection"]["models"])
    for name, m in PARAMS["detection"]["chain"].items():
        assert f"{m['backbone']}_{m['init']}" in known, name
        known.add(name)
    for name, m in PARAMS["sim2real"]["models"].items():
        assert f"{m['backbone']}_{m['init']}" in known, name


_CONVERT_STUB = """\
import yaml
from lab.conversion import ConvertConfig, convert_sources, sources_from_config
from lab.params import load_config
from pathlib import Path
cfg = load_config(ConvertConfig, yaml.safe_load(open("params.yaml"))["convert"], section="convert")
convert_sources(sources_from_config(cfg), out_dir=cfg.out_dir, fractions=cfg.splits, seed=cfg.seed,
                margin=cfg.box_margin_px, skip_bad=cfg.skip_bad, label_min_iou=cfg.label_min_iou,
                label_disagreement=cfg.label_disagreement, root=Path.cwd())
for out in (cfg.metrics, "reports/02_dataset_conversion.html"):
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text("stub")
"""


@pytest.mark.skipif(__import__("importlib").util.find_spec("dvc") is None, reason="dvc not installed")
def test_setting_the_real_root_reruns_no_render_trained_stage(tmp_path, monkeypatch):
    """Issue 20: ``dvc status`` in a scratch DVC project made of the real dvc.yaml (every command but
    the conversion's stubbed, deps, outs and params as they are; the stages that name no COCO path
    left out, as they can only go stale through one kept) and params.yaml. The conversion runs
    the lab's code on tiny fixtures; after ``convert.sdi_root`` moves to a real StrawDI root and the
    conversion reruns, no stage trained on the renders is stale (their COCO folders are byte-identical),
    while a stage that reads the real ``sdi`` folder is. DVC's Python API (``dvc.repo.Repo``: init,
    reproduce, commit, status) as its command line runs it, in-process for speed."""
    import json
    import sys

    from _datasets_fixtures import make_dataset2, make_dyson, make_strawdi_root
    from dvc.repo import Repo

    monkeypatch.setenv("DVC_NO_ANALYTICS", "1")
    monkeypatch.chdir(tmp_path)
    stages = {}
    for name, st in DVC["stages"].items():
        if "coco" not in json.dumps(st) and name != "convert":
            continue  # no dep on the conversion's output: stale only through a stage kept here
        st = dict(st)
        if "foreach" in st:
            st["do"] = dict(st["do"], cmd="echo stub")
        else:
            st["cmd"] = f"{sys.executable} convert_stub.py" if name == "convert" else "echo stub"
        stages[name] = st
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump({**DVC, "stages": stages}, sort_keys=False))
    params_text = (ROOT / "params.yaml").read_text()
    (tmp_path / "params.yaml").write_text(params_text)
    (tmp_path / "convert_stub.py").write_text(_CONVERT_STUB)
    conv = PARAMS["convert"]
    make_dyson(tmp_path / conv["dataset1_root"], n=2)
    make_dataset2(tmp_path / conv["dataset2_root"], n=2)
    make_strawdi_root(tmp_path / conv["sdi_root"], per_split={"test": 2}, pictures=False)  # as the default: test.zip
    Repo.init(str(tmp_path), no_scm=True).close()
    with Repo(str(tmp_path)) as repo:
        for s in repo.index.stages:  # every dep and out a placeholder, but what the conversion writes
            for entry in (*s.deps, *s.outs):
                p = tmp_path / entry.def_path
                if p.exists() or (entry.def_path + "/").startswith(conv["out_dir"] + "/"):
                    continue
                if p.suffix:
                    p.parent.mkdir(parents=True, exist_ok=True)
                    p.write_text(f"placeholder {entry.def_path}")
                else:
                    p.mkdir(parents=True)
                    (p / "placeholder").write_text(entry.def_path)
        repo.reproduce("convert", single_item=True)
        repo.commit(force=True)
    coco = tmp_path / conv["out_dir"]
    before = {p.relative_to(coco): p.read_bytes() for p in coco.rglob("*.json") if p.parts[-2] != "sdi"}
    real = make_strawdi_root(tmp_path / "StrawDI_Db1", per_split={"val": 1, "test": 1})
    line = f"sdi_root: {conv['sdi_root']}"
    assert params_text.count(line) == 1
    (tmp_path / "params.yaml").write_text(params_text.replace(line, f"sdi_root: {real}"))
    with Repo(str(tmp_path)) as repo:
        assert set(repo.status()) == {"convert"}  # before it reruns: only the conversion's param changed
        repo.reproduce("convert", single_item=True)
        stale = set(repo.status())
    assert {p.relative_to(coco): p.read_bytes() for p in coco.rglob("*.json") if p.parts[-2] != "sdi"} == before
    render_trained = ({f"detection@{n}" for n in PARAMS["detection"]["models"]}
                      | {f"detection_chain@{n}" for n in PARAMS["detection"]["chain"]})
    assert render_trained and not stale & render_trained, f"render-trained stages rerun: {sorted(stale & render_trained)}"
    assert "sim_to_real" in stale, stale  # the real-picture stage does see the new real data set
    assert "convert" not in stale and "detection_summary" not in stale and "synthesize_dataset1" not in stale
