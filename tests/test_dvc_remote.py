"""A DVC remote for a team: what one machine computed and pushed, a fresh clone pulls and does not recompute.

A tiny DVC project in a temp folder (not the lab's pipeline: too slow): one stage, a local-folder
remote as the default, ``dvc push``; ``git clone`` of it, ``dvc pull``; then ``dvc status`` is clean,
``dvc repro`` has nothing to do (the stage's command never runs in the clone) and the product is there.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

#: the fresh clone's pull + status + repro (issue 32's target)
CLONE_BUDGET_S = 10.0

STAGE = """\
import sys
from pathlib import Path

import yaml

scale = yaml.safe_load(Path("params.yaml").read_text())["make"]["scale"]
values = [int(v) for v in Path("data.txt").read_text().split()]
Path("product.txt").write_text("\\n".join(str(scale * v) for v in values) + "\\n")
with open(sys.argv[1], "a") as log:  # outside the repository: counts the runs of this command
    log.write("ran\\n")
"""


def _env(tmp: Path) -> dict:
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "DVC_SITE_CACHE_DIR": str(tmp / "site_cache"),
           "GIT_AUTHOR_NAME": "lab", "GIT_AUTHOR_EMAIL": "lab@example.org",
           "GIT_COMMITTER_NAME": "lab", "GIT_COMMITTER_EMAIL": "lab@example.org", "GIT_CONFIG_NOSYSTEM": "1"}
    env.pop("GIT_DIR", None)
    env.pop("GIT_WORK_TREE", None)
    return env


def _run(args, cwd: Path, env: dict) -> str:
    cmd = [sys.executable, "-m", "dvc", *args[1:]] if args[0] == "dvc" else list(args)
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, f"{' '.join(args)} in {cwd}:\n{res.stdout}\n{res.stderr}"
    return res.stdout


@pytest.fixture(scope="module")
def team(tmp_path_factory):
    """Machine A: init, run, push to the remote; machine B: a fresh clone that pulls."""
    tmp = tmp_path_factory.mktemp("team")
    env = _env(tmp)
    a, b, remote, runs = tmp / "a", tmp / "b", tmp / "remote", tmp / "runs.log"
    a.mkdir()
    remote.mkdir()
    for args in (["git", "init", "-q", "-b", "main"], ["dvc", "init", "-q"],
                 ["dvc", "config", "core.check_update", "false"]):
        _run(args, a, env)
    (a / "make.py").write_text(STAGE)
    (a / "data.txt").write_text("1 2 3\n")
    (a / "params.yaml").write_text("make:\n  scale: 7\n")
    _run(["dvc", "stage", "add", "-q", "-n", "make", "-d", "make.py", "-d", "data.txt", "-p", "make.scale",
          "-o", "product.txt", f"{sys.executable} make.py {runs}"], a, env)
    _run(["dvc", "repro", "-q"], a, env)
    _run(["dvc", "remote", "add", "-d", "team", str(remote)], a, env)
    _run(["dvc", "push", "-q"], a, env)
    _run(["git", "add", ".gitignore", "dvc.yaml", "dvc.lock", "params.yaml", "make.py", "data.txt", ".dvc/config",
          ".dvcignore"], a, env)
    _run(["git", "commit", "-q", "-m", "make product.txt"], a, env)
    t0 = time.perf_counter()
    _run(["git", "clone", "-q", str(a), str(b)], tmp, env)
    pulled = not (b / "product.txt").exists()
    _run(["dvc", "pull", "-q"], b, env)
    status = _run(["dvc", "status"], b, env)
    repro = _run(["dvc", "repro"], b, env)
    return {"a": a, "b": b, "remote": remote, "runs": runs, "status": status, "repro": repro,
            "pulled": pulled, "clone_s": time.perf_counter() - t0}


def test_the_remote_holds_the_product(team):
    assert any(p.is_file() for p in (team["remote"] / "files").rglob("*"))  # DVC 3's content-addressed store


def test_fresh_clone_pulls_the_product_and_recomputes_nothing(team):
    b = team["b"]
    assert team["pulled"]  # git alone does not bring it
    assert (b / "product.txt").read_text() == (team["a"] / "product.txt").read_text() == "7\n14\n21\n"
    assert "up to date" in team["status"].lower() and "changed" not in team["status"].lower()
    assert "up to date" in team["repro"].lower() and "Running stage" not in team["repro"]
    assert team["runs"].read_text().splitlines() == ["ran"]  # once, on machine A
    print(f"git clone + dvc pull + status + repro: {team['clone_s']:.1f} s")
    assert team["clone_s"] < CLONE_BUDGET_S
