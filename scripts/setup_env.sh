#!/usr/bin/env bash
# Set up the lab's environment in .venv: system library, pinned packages, Detectron-2,
# the lab package (editable) and the Jupyter kernel. Idempotent: a stamp file holds the
# hash of everything that defines the environment; a second run with the same inputs
# does nothing.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}
STAMP="$VENV/.lab-setup-stamp"
quiet() { grep -v "is ignored: it is neither a file nor a directory" || true; }

# optional, before the stamp check (it is no part of .venv): Debian's chromium for tests/test_browser.py (the reports in a real browser), with
# LAB_CHROMIUM=1; without it the browser test is skipped with the reason
if [ "${LAB_CHROMIUM:-0}" = "1" ] && ! command -v chromium >/dev/null; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: installing the system package chromium (LAB_CHROMIUM=1, for tests/test_browser.py)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium >/dev/null \
      || echo "setup: chromium could not be installed; tests/test_browser.py will be skipped" >&2
  else
    echo "setup: LAB_CHROMIUM=1 needs root and apt-get; install chromium yourself (e.g. 'sudo apt-get install chromium')," >&2
    echo "       or tests/test_browser.py is skipped" >&2
  fi
fi

# the hash of what defines the environment
want=$(cat environment.txt pyproject.toml scripts/setup_env.sh scripts/install_detectron2.sh \
        scripts/detectron2/vision.cpp | sha256sum | cut -d' ' -f1)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && [ -x "$VENV/bin/python" ]; then
  echo "setup: environment up to date ($VENV)"
  exit 0
fi

# Open3D's wheel links against libusb-1.0
if ! ldconfig -p 2>/dev/null | grep -q "libusb-1.0.so.0"; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: installing the system package libusb-1.0-0 (needed by open3d)"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
  else
    echo "setup: open3d needs the system library libusb-1.0; install it first," >&2
    echo "       e.g. 'sudo apt-get install libusb-1.0-0' (Debian/Ubuntu) or 'sudo dnf install libusb1'" >&2
    exit 1
  fi
fi

"$PYTHON" -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null || {
  echo "setup: Python 3.11 is required (found $("$PYTHON" --version 2>&1)); set PYTHON=/path/to/python3.11" >&2
  exit 1
}
[ -x "$VENV/bin/python" ] || { echo "setup: creating $VENV"; "$PYTHON" -m venv "$VENV"; }
PY="$VENV/bin/python"

echo "setup: installing environment.txt (a few minutes the first time)"
"$PY" -m pip install -q --disable-pip-version-check "pip==25.3" 2>&1 | quiet
"$PY" -m pip install -q --disable-pip-version-check -r environment.txt 2>&1 | quiet
"$PY" -c "import torch, cv2, open3d, sklearn, pycocotools, papermill, dvc" \
  || { echo "setup: the pinned packages did not import" >&2; exit 1; }

bash scripts/install_detectron2.sh "$PY"

echo "setup: installing the lab package (editable)"
"$PY" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e . 2>&1 | quiet

# the kernel papermill runs (-k python3) and JupyterLab offers, bound to this venv
"$PY" -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (strawberry-lab)" >/dev/null

echo "$want" > "$STAMP"
echo "setup: done"
