"""The reports as a reader sees them: index.html and a stage report opened in headless
Chromium (Debian's ``chromium``; ``scripts/setup_env.sh`` installs it with ``LAB_CHROMIUM=1``),
driven over the DevTools protocol. Skipped, with the reason printed, when Chromium or
websocket-client is missing.

Checks: the *paper vs lab* table is in the first screen of the index; no code is visible in a
stage report until "show code" is pressed, and all of it after; every link resolves to a file
on disk; no request leaves the machine (only file:, data:, about: and blob: URLs). A screenshot
of each page goes to the test's folder, and to ``reports/screenshots/`` when the pipeline's own
``reports/index.html`` exists (checked the same way).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import time
import urllib.parse
import urllib.request
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from lab import io, pipeline, report
from lab.config import project_root

LOCAL_SCHEMES = ("file:", "data:", "about:", "blob:")


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    reason = ("no Chromium on PATH (chromium / chromium-browser / google-chrome): install Debian's "
              "chromium, e.g. LAB_CHROMIUM=1 bash scripts/setup_env.sh or apt-get install chromium")
    print(f"SKIPPED test_browser: {reason}")
    pytest.skip(reason)


class _Page:
    """One Chromium tab over the DevTools protocol: commands in, events kept."""

    def __init__(self, ws):
        self.ws, self.next_id, self.events = ws, 0, []

    def send(self, method: str, params: dict | None = None, *, timeout: float = 20.0) -> dict:
        self.next_id += 1
        self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params or {}}))
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)
        raise TimeoutError(method)

    def wait_event(self, method: str, *, timeout: float = 20.0) -> dict:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for i, e in enumerate(self.events):
                if e.get("method") == method:
                    return self.events.pop(i)
            self.events.append(json.loads(self.ws.recv()))
        raise TimeoutError(method)

    def js(self, expression: str):
        res = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True, "awaitPromise": True})
        if "exceptionDetails" in res:
            raise RuntimeError(f"{expression}: {res['exceptionDetails']}")
        return res["result"].get("value")

    def open(self, path: Path) -> None:
        self.events.clear()
        self.send("Page.navigate", {"url": path.resolve().as_uri()})
        self.wait_event("Page.loadEventFired")

    def requests(self) -> list[str]:
        return [e["params"]["request"]["url"] for e in self.events if e.get("method") == "Network.requestWillBeSent"]

    def screenshot(self, out: Path) -> Path:
        data = self.send("Page.captureScreenshot", {"format": "png"})["data"]
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(base64.b64decode(data))
        return out


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    binary = _chromium()
    websocket = pytest.importorskip("websocket", reason="websocket-client is not installed")
    profile = tmp_path_factory.mktemp("chromium-profile")
    proc = subprocess.Popen(
        [binary, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--disable-extensions",
         "--remote-allow-origins=*", "--remote-debugging-port=0", f"--user-data-dir={profile}",
         "--window-size=1280,900", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        port_file = profile / "DevToolsActivePort"
        end = time.monotonic() + 20
        while not (port_file.is_file() and port_file.read_text().strip()) and time.monotonic() < end:
            time.sleep(0.05)
        if not port_file.is_file():
            pytest.fail("Chromium started but opened no DevTools port in 20 s")
        port = port_file.read_text().split()[0]
        targets = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}/json", timeout=10).read())
        ws_url = next(t["webSocketDebuggerUrl"] for t in targets if t.get("type") == "page")
        ws = websocket.create_connection(ws_url, timeout=20, suppress_origin=True)
        tab = _Page(ws)
        tab.send("Page.enable")
        tab.send("Network.enable")
        tab.send("Emulation.setDeviceMetricsOverride", {"width": 1280, "height": 900, "deviceScaleFactor": 1,
                                                        "mobile": False})
        yield tab
        ws.close()
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A tiny index and the stage report it links, rendered by the lab's own functions."""
    tmp = tmp_path_factory.mktemp("reports")
    nb = new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    params = new_code_cell("params = None")
    params.metadata["tags"] = ["parameters"]
    nb.cells = [new_markdown_cell("# Camera calibration\nRMS 0.067 px against P2's 0.184 px."), params,
                new_code_cell("import matplotlib\nmatplotlib.use('Agg')\nimport matplotlib.pyplot as plt\n"
                              "plt.plot([0, 1], [0, 1]); plt.show()\nprint('rms', params['rms'])")]
    nbformat.write(nb, str(tmp / "01_calibration.ipynb"))
    pipeline.run_notebook(tmp / "01_calibration.ipynb", tmp / "01_calibration.html", parameters={"rms": 0.067},
                          progress=False)
    (tmp / "01_calibration.ipynb").unlink()
    (tmp / "metrics").mkdir()
    io.write_json(tmp / "metrics" / "01_calibration.json", {"rms_px": 0.067, "source": "synthetic",
                                                           "machine": report.machine_info()})
    report.build_index(tmp, models=["R50-FPN_dataset1"], commit="test")
    return tmp


def _check_links(page: _Page) -> None:
    hrefs = page.js("[...document.querySelectorAll('a[href]')].map(a => a.href)")
    assert hrefs, "the page links nothing"
    for href in hrefs:
        assert href.startswith("file:"), f"link leaves the machine: {href}"
        target = Path(urllib.parse.unquote(urllib.parse.urlparse(href).path))
        assert target.is_file(), f"broken link {href}"


def _check_offline(page: _Page) -> None:
    sent = page.requests()
    assert sent, "no request recorded (Network domain not enabled?)"
    leaving = [u for u in sent if not u.startswith(LOCAL_SCHEMES)]
    assert not leaving, f"requests leave the machine: {leaving}"


def _check_index(page: _Page, index: Path, shot: Path) -> str:
    page.open(index)
    box = page.js("(() => { const r = document.getElementById('headline').getBoundingClientRect();"
                  " return [r.top, r.height, window.innerHeight]; })()")
    assert box[1] > 0 and box[0] < box[2], f"the paper vs lab table is not in the first screen: {box}"
    assert page.js("document.querySelectorAll('#headline tbody tr').length") > 0
    _check_links(page)
    _check_offline(page)
    page.screenshot(shot)
    return page.js("document.querySelector('#headline a[href]') && document.querySelector('#headline a[href]').href")


# checkVisibility: false inside a closed <details> (its content is content-visibility: hidden,
# which getBoundingClientRect does not see), display: none or visibility: hidden
_VISIBLE_CODE = ("[...document.querySelectorAll('.jp-InputArea-editor')]"
                 ".filter(e => e.checkVisibility({visibilityProperty: true})).length")


def _check_stage(page: _Page, html: Path, shot: Path) -> None:
    page.open(html)
    n_code = page.js("document.querySelectorAll('.jp-InputArea-editor').length")
    assert n_code > 0, "the report carries no code"
    page.screenshot(shot)
    assert page.js(_VISIBLE_CODE) == 0, "code is visible before 'show code' is pressed"
    page.js("document.getElementById('lab-code-toggle').click()")
    assert page.js(_VISIBLE_CODE) == n_code, "'show code' does not show every cell's code"
    assert page.js("document.getElementById('lab-code-toggle').textContent") == "hide code"
    page.js("document.getElementById('lab-code-toggle').click()")
    assert page.js(_VISIBLE_CODE) == 0
    _check_offline(page)


def test_index_and_stage_report_in_chromium(page, built):
    first = _check_index(page, built / "index.html", built / "index.png")
    assert first and first.endswith("/01_calibration.html")
    _check_stage(page, built / "01_calibration.html", built / "01_calibration.png")
    assert (built / "index.png").stat().st_size > 1000


def test_the_pipeline_reports_in_chromium(page):
    reports = project_root() / "reports"
    index = reports / "index.html"
    if not index.is_file():
        reason = "reports/index.html not built (run dvc repro first)"
        print(f"SKIPPED test_the_pipeline_reports_in_chromium: {reason}")
        pytest.skip(reason)
    shots = Path(os.environ.get("LAB_SCREENSHOTS", reports / "screenshots"))
    first = _check_index(page, index, shots / "index.png")
    if first:
        target = Path(urllib.parse.unquote(urllib.parse.urlparse(first).path))
        _check_stage(page, target, shots / f"{target.stem}.png")
