"""`make lab` works offline: the lab's JupyterLab settings switch the Jupyter news prompt and
the update check off (issue 16, item 4)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = ROOT / "configs" / "jupyterlab"
ANNOUNCEMENTS = "@jupyterlab/apputils-extension:announcements"
NOTIFICATION = "@jupyterlab/apputils-extension:notification"


def test_make_lab_uses_the_project_settings_and_no_network_feeds():
    cmd = subprocess.run(["make", "-n", "lab"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    cmd = cmd.replace("\\\n", " ")
    assert f"--LabApp.app_settings_dir={SETTINGS}" in cmd
    assert "--LabApp.news_url=None" in cmd
    assert "--LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate" in cmd


def test_announcements_plugin_is_disabled_in_the_page_config():
    from jupyterlab_server.config import get_page_config

    page = get_page_config([], app_settings_dir=str(SETTINGS))
    assert ANNOUNCEMENTS in page["disabledExtensions"]


def test_overrides_turn_news_and_update_check_off_and_match_the_installed_schema():
    from jupyterlab.commands import get_app_dir

    overrides = json.loads((SETTINGS / "overrides.json").read_text())
    assert overrides[NOTIFICATION] == {"fetchNews": "false", "checkForUpdates": False}
    schema_path = Path(get_app_dir()) / "schemas" / "@jupyterlab" / "apputils-extension" / "notification.json"
    if not schema_path.exists():
        pytest.skip(f"no JupyterLab schema at {schema_path}")
    props = json.loads(schema_path.read_text())["properties"]
    assert overrides[NOTIFICATION]["fetchNews"] in {c["const"] for c in props["fetchNews"]["oneOf"]}
    assert props["checkForUpdates"]["type"] == "boolean"
    assert set(overrides[NOTIFICATION]) <= set(props), "a key the installed JupyterLab does not know"
