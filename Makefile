# strawberry-lab. `make` lists the targets.
.DEFAULT_GOAL := help
SHELL := /bin/bash
VENV ?= .venv
BIN := $(VENV)/bin
export PATH := $(abspath $(BIN)):$(PATH)
export PYTHONHASHSEED := 0

.PHONY: help setup repro test lab clean-reports

help: ## list the targets
	@grep -E '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-14s %s\n", $$1, $$2}'

setup: ## create .venv and install everything (idempotent)
	@bash scripts/setup_env.sh

repro: setup ## rebuild every result of the two papers: dvc repro
	$(BIN)/dvc repro

test: setup ## run the test suite
	$(BIN)/python -m pytest

# configs/jupyterlab: the lab's JupyterLab settings (offline: no Jupyter news prompt, no update check);
# page_config.json disables the announcements plugin, overrides.json sets fetchNews/checkForUpdates off
LAB_SETTINGS := $(CURDIR)/configs/jupyterlab

lab: setup ## open JupyterLab on 127.0.0.1 with the project kernel (offline: no news, no update check)
	$(BIN)/jupyter lab --ip=127.0.0.1 --no-browser --notebook-dir=. \
	  --LabApp.extension_manager=readonly --LabApp.app_settings_dir=$(LAB_SETTINGS) \
	  --LabApp.news_url=None --LabApp.check_for_updates_class=jupyterlab.NeverCheckForUpdate \
	  $(if $(filter 0,$(shell id -u)),--allow-root,)

clean-reports: ## delete rendered reports (dvc repro rebuilds them)
	rm -rf reports/*.html reports/metrics/*.json
