"""report.html (gafd.html_report) and `gafd view`: a self-contained page, checked in a real headless
browser (Debian's chromium, driven over the Chrome DevTools protocol) when one is installed."""

from __future__ import annotations

import base64
import contextlib
import io
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gafd.cli import main
from gafd.html_report import embedded_scene, viewer_js

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def design_dir(tmp_path_factory):
    from gafd.design_config import load_design_config
    from gafd.export import write_design
    from gafd.pipeline import run_design
    from gafd.printcheck import check_design
    from gafd.report import design_markdown

    d = run_design(load_design_config("case_study_1"))
    rep = d.report() | {"print_check": check_design(d)}
    out = tmp_path_factory.mktemp("html") / "cs1"
    write_design(out, report=rep, report_md=design_markdown(rep), design=d, pictures=True)
    return out


def test_page_is_self_contained_with_the_scene_and_licence(design_dir):
    page = (design_dir / "report.html").read_text()
    rep = json.loads((design_dir / "report.json").read_text())
    assert "report.html" in rep["files"]
    # nothing is fetched: no external script, stylesheet, image or module
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", page)
    assert "SPDX-License-Identifier: MIT" in page and "MIT License" in page  # three.js and trimesh licences
    assert viewer_js() in page
    size = len(page.encode())
    assert size < 4_000_000, f"report.html is {size} bytes"
    glb, meta = embedded_scene(design_dir / "report.html")
    nodes = set(trimesh.load(io.BytesIO(glb), file_type="glb").graph.nodes_geometry)
    assert {"finger_left", "finger_right", "part_0", "part_1"} <= nodes
    assert {n for n in nodes if n.startswith("patch_")} == {"patch_0_left", "patch_0_right", "patch_1_left", "patch_1_right"}
    assert [p["name"] for p in meta["parts"]] == [p["name"] for p in rep["parts"]]
    # the closed jaw shift of each part is the one its placed fingers have
    for p, entry in zip(meta["parts"], rep["parts"]):
        assert p["closed_dx_mm"]["left"] == pytest.approx(entry["contact"]["left"]["advance_mm"])
        assert p["closed_dx_mm"]["right"] == pytest.approx(-entry["contact"]["right"]["advance_mm"])
    # every picture is embedded, and the tables hold the report's figures
    assert page.count('src="data:image/png;base64,') == len(rep["pictures"]) > 0
    for p in rep["parts"]:
        assert f"{p['epsilon_final']:.4f}" in page and f"{p['contact']['left']['Ap_mm2']:.0f}" in page
    for flag in rep["print_check"]["flags"]:
        assert flag.replace("<", "&lt;") in page
    for c in rep["print_check"]["fingers"].values():  # the steepest unsupported face of each finger
        if c["overhang"].get("worst_deg") is not None:
            assert f"steepest {c['overhang']['worst_deg']:.0f}°" in page


def test_validate_rewrites_the_page_with_the_pick(design_dir, tmp_path):
    from gafd.validate import rewrite_report_html

    folder = tmp_path / "v"
    shutil.copytree(design_dir, folder)
    rep = json.loads((folder / "report.json").read_text())
    rep["parts"][0]["sim"] = {"success": True, "holding_force_N": 12.34}
    rep["parts"][1]["sim"] = {"success": False, "holding_force_N": 0.5}
    before = embedded_scene(folder / "report.html")
    rewrite_report_html(folder, rep)
    page = (folder / "report.html").read_text()
    rows = re.findall(r"<tr><td><span.*?</tr>", page)
    assert ">ok</td><td>12.3</td>" in rows[0] and ">failed</td><td>0.5</td>" in rows[1]
    assert embedded_scene(folder / "report.html") == before
    # a folder without a page gets one with the fingers alone
    (folder / "report.html").unlink()
    rewrite_report_html(folder, rep)
    glb, meta = embedded_scene(folder / "report.html")
    assert set(trimesh.load(io.BytesIO(glb), file_type="glb").graph.nodes_geometry) == {"finger_left", "finger_right"}
    assert meta["parts"] == []


# ----------------------------------------------------------------------------- gafd view


def test_view_opens_the_page(design_dir, monkeypatch, capsys):
    import webbrowser

    opened = []
    monkeypatch.setattr(webbrowser, "open", lambda url, *a, **k: opened.append(url) or True)
    assert main(["view", str(design_dir)]) == 0
    assert opened == [(design_dir / "report.html").resolve().as_uri()]
    monkeypatch.setattr(webbrowser, "open", lambda url, *a, **k: False)
    assert main(["view", str(design_dir)]) == 0
    assert "--serve" in capsys.readouterr().out


def test_view_refuses_a_folder_without_a_page(tmp_path, capsys):
    assert main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no report.html" in err[0]
    assert main(["view", str(tmp_path / "nope")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    (tmp_path / "report.html").write_text("x")
    assert main(["view", str(tmp_path), "--serve", "70000"]) == 2
    assert "--serve must be" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_view_serves_the_folder(design_dir):
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "gafd.cli", "view", str(design_dir), "--serve", str(port)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 30
        body = None
        while time.monotonic() < deadline and body is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/report.html", timeout=5) as r:
                    body = r.read()
            except OSError:
                time.sleep(0.2)
        assert body == (design_dir / "report.html").read_bytes()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


# ----------------------------------------------------------------------------- headless chromium


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if path := shutil.which(name):
            return path
    return None


CHROMIUM_FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--disable-extensions", "--mute-audio",
    # WebGL without a GPU: ANGLE on SwiftShader (Chromium's software GL)
    "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--window-size=1200,1400", "--remote-debugging-port=0", "--remote-allow-origins=*",
]


class _DevTools:
    """A headless chromium and one page, driven over the Chrome DevTools protocol (websockets)."""

    def __init__(self, exe: str, profile: Path) -> None:
        from websockets.sync.client import connect

        self.proc = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "about:blank"],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        port_file = profile / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not port_file.is_file() or len(port_file.read_text().split()) < 2:
            if time.monotonic() > deadline or self.proc.poll() is not None:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        targets = []
        while not targets:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
                targets = [t for t in json.load(r) if t.get("type") == "page"]
            if time.monotonic() > deadline:
                raise RuntimeError("chromium opened no page")
        self._stack = contextlib.ExitStack()
        self.ws = self._stack.enter_context(connect(targets[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=30))
        self.events: list[dict] = []
        self._id = 0
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.call(f"{domain}.enable")

    def call(self, method: str, timeout: float = 120.0, **params) -> dict:
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self.ws.recv(timeout=max(deadline - time.monotonic(), 0.1)))
            if msg.get("id") == self._id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            self.events.append(msg)

    def js(self, expr: str, timeout: float = 120.0):
        r = self.call("Runtime.evaluate", timeout=timeout, expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r:
            raise RuntimeError(f"{expr}: {r['exceptionDetails']}")
        return r["result"].get("value")

    def errors(self) -> list[str]:
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(" ".join(str(a.get("value", a.get("description"))) for a in p.get("args", [])))
            elif m == "Runtime.exceptionThrown":
                out.append(str(p.get("exceptionDetails", {}).get("exception", {}).get("description") or p))
            elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
                out.append(p["entry"].get("text", ""))
        return out

    def canvas(self) -> np.ndarray:
        from PIL import Image

        self.js("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
        rect = self.js("(() => { const b = document.querySelector('#canvas-box canvas').getBoundingClientRect();"
                       " return [b.x + window.scrollX, b.y + window.scrollY, b.width, b.height]; })()")
        x, y, w, h = rect
        shot = self.call("Page.captureScreenshot", format="png", captureBeyondViewport=True,
                         clip={"x": x, "y": y, "width": w, "height": h, "scale": 1})
        return np.asarray(Image.open(io.BytesIO(base64.b64decode(shot["data"]))).convert("RGB"), dtype=np.float64)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._stack.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    exe = _chromium()
    if exe is None:
        pytest.skip("no chromium on this machine (apt-get install -y chromium; .ci/run installs it where apt is available)")
    pytest.importorskip("websockets", reason="the DevTools driver needs the websockets package (dev extra)")
    b = _DevTools(exe, tmp_path_factory.mktemp("chromium-profile"))
    try:
        yield b
    finally:
        b.close()


@pytest.mark.slow
def test_page_in_headless_chromium(design_dir, browser, tmp_path):
    browser.call("Page.navigate", url=(design_dir / "report.html").resolve().as_uri())
    deadline = time.monotonic() + 120
    while browser.js("!!(document.body && document.body.dataset.gafdReady === '1')") is not True:
        assert time.monotonic() < deadline, f"the page never drew its scene; errors: {browser.errors()}"
        time.sleep(0.2)
    assert browser.errors() == []
    urls = [e["params"]["request"]["url"] for e in browser.events if e.get("method") == "Network.requestWillBeSent"]
    assert urls and all(u.split(":", 1)[0] in ("file", "data", "blob") for u in urls), urls  # no network
    assert browser.js("document.querySelectorAll('#parts-table tr').length") == 3  # header + 2 parts
    assert browser.js("document.querySelectorAll('#fingers-table tr').length") == 3
    assert browser.js("document.querySelectorAll('img').length") > 0
    assert browser.js("document.querySelectorAll('img')[0].naturalWidth") > 0  # the embedded PNGs decode

    full = browser.canvas()
    from PIL import Image

    Image.fromarray(full.astype(np.uint8)).save(tmp_path / "report_canvas.png")
    ink = (np.abs(full - 255.0).sum(axis=2) > 30).mean()
    assert 0.02 < ink < 0.9, f"the canvas is blank or flat (ink {ink:.3f})"
    # the fingers and the parts are drawn in their colours (blue left finger, orange right, green ball)
    assert (np.abs(full - [51, 115, 204]).sum(axis=2) < 120).mean() > 0.002
    assert (np.abs(full - [230, 128, 38]).sum(axis=2) < 120).mean() > 0.002

    browser.js("document.getElementById('part-0').click()")  # hide the ball
    assert browser.js("document.getElementById('part-0').checked") is False
    no_ball = browser.canvas()
    assert np.abs(no_ball - full).mean() > 0.5, "hiding a part did not change the picture"
    browser.js("document.getElementById('part-0').click()")
    again = browser.canvas()
    assert np.abs(again - full).mean() < 0.2, "showing the part again did not restore the picture"
    browser.js("document.getElementById('jaw-open').click()")
    opened = browser.canvas()
    assert np.abs(opened - full).mean() > 0.5, "opening the jaws did not change the picture"
    browser.js("document.getElementById('jaw-closed-1').click()")
    assert np.abs(browser.canvas() - opened).mean() > 0.5
    assert browser.errors() == []
