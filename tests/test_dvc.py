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
        if full == "detection.models" and "foreach" in DVC["stages"][name]:
            continue  # the list the stages are made from: each stage gets its own model through -p
        if isinstance(value, dict):  # listed key by key below it, e.g. detection.profiles.cpu
            chosen = PARAMS[section].get("profile") if key == "profiles" else None
            assert f"{full}.{chosen}" in listed, f"stage {name}: {full} (or the part it reads) is not in its params"
        else:
            pytest.fail(f"stage {name}: receives {full} but dvc.yaml does not list it")


def test_model_folders_a_stage_reads_are_trained_by_the_pipeline():
    """A stage that depends on a model folder (sim-to-real, the summary's serve benchmark) names one
    that ``detection.models`` trains: a folder no stage writes would stop ``dvc repro``."""
    trained = {f"{PARAMS['detection']['models_dir']}/{name}" for name in PARAMS["detection"]["models"]}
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
                assert model == "backbones" or model in PARAMS["detection"]["models"], (
                    f"stage {name}: depends on {path}, which no stage writes")
    for entry in DVC.get("plots", []):
        for spec in (entry.values() if isinstance(entry, dict) else []):
            for path in (spec or {}).get("y", {}) if isinstance(spec, dict) else []:
                if path.startswith(PARAMS["detection"]["models_dir"] + "/"):
                    assert "/".join(path.split("/")[:3]) in trained, f"plot reads {path}, which no stage trains"
    for bb in PARAMS["sim2real"]["backbones"]:
        assert f"{bb}_{PARAMS['sim2real']['renders_dataset']}" in PARAMS["detection"]["models"]
