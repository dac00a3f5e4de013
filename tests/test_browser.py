"""End to end in a real headless Chromium: open the running workbench, start a rollout of the shipped
InfraVLA checkpoint, wait until the embedded Rerun viewer shows its camera frames, save a screenshot.

Skipped when no chromium is installed (``apt-get install -y chromium``), unless
INFRAVLA_REQUIRE_BROWSER=1 (CI sets it), where a missing browser is a failure.
"""

import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from infravla.viz.browser import Browser, chromium, colour_share, crop, start_workbench, wait_http
from infravla.viz.recording import recording_entities, verify_recording
from infravla.viz.viewer import free_port

if chromium() is None:
    if os.environ.get("INFRAVLA_REQUIRE_BROWSER") == "1":
        raise RuntimeError("INFRAVLA_REQUIRE_BROWSER=1 but no chromium is installed (apt-get install -y chromium)")
    pytest.skip("no chromium installed (apt-get install -y chromium)", allow_module_level=True)


def test_workbench_in_a_real_browser(tmp_path):
    port, cdp = free_port(), free_port()
    rec_dir = tmp_path / "recordings"
    app = start_workbench(port, rec_dir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    browser = None
    try:
        wait_http(f"http://127.0.0.1:{port}/_stcore/health", 60, "the workbench")
        browser = Browser(cdp)
        browser.send("Page.enable")
        browser.watch_network()
        browser.send("Page.navigate", url=f"http://127.0.0.1:{port}/")
        browser.wait_js(
            "document.body && document.body.innerText.includes('InfraVLA Workbench')", 90, "the app to load"
        )
        # an edit first: a sampled scenario replaces the default one (a reload must keep it, below)
        first = browser.wait_js(
            "(document.body.innerText.match(/Current scenario: (\\S+)/) || [])[1]", 60, "the scenario's name"
        )
        browser.click('summary, [data-testid="stExpander"] *', "Load, save, sample", prefix=True)
        browser.click("button", "Sample a random scenario")
        browser.wait_js(
            f"(document.body.innerText.match(/Current scenario: (\\S+)/) || [])[1] !== {first!r}",
            60,
            "a sampled scenario",
        )
        browser.click("label", "Rollout", prefix=True)
        rect, deadline = None, time.monotonic() + 60
        while rect is None and time.monotonic() < deadline:
            rect = browser.viewer_rect()
            time.sleep(0.5)
        assert rect is not None, "the embedded Rerun viewer never appeared"
        # before Run the viewer already shows the scenario (the preview: plan view, views from the start)
        below_bar = {"x": 0, "y": 32, "width": rect["width"], "height": rect["height"] - 32}
        preview, deadline = b"", time.monotonic() + 150  # software WebGL: the viewer loads in 10-20 s
        while time.monotonic() < deadline:
            preview = browser.screenshot(clip=browser.viewer_rect() or rect)
            if colour_share(preview) > 0.01:
                break
            time.sleep(1.0)
        (tmp_path / "preview.png").write_bytes(preview)
        assert colour_share(preview) > 0.01, f"the viewer showed no preview of the scenario before Run; see {tmp_path}"
        browser.click("button", "Run", timeout=90, enabled=True)
        browser.wait_js("document.body.innerText.includes('step ')", 60, "the rollout to start")
        bright, png, moved = 0.0, b"", 0.0
        deadline = time.monotonic() + 150
        while time.monotonic() < deadline:  # the rollout's frames: coloured, and not the preview's picture
            rect = browser.viewer_rect() or rect
            png = browser.screenshot(clip=rect)
            bright = colour_share(png)
            a, b = crop(png, below_bar), crop(preview, below_bar)
            moved = float(np.abs(a.astype(np.int16) - b).mean()) if a.shape == b.shape else 255.0
            if bright > 0.01 and moved > 1.0:
                break
            time.sleep(1.0)
        (tmp_path / "viewer.png").write_bytes(png)
        shot = browser.screenshot()
        (tmp_path / "workbench.png").write_bytes(shot)
        out = os.environ.get("INFRAVLA_SCREENSHOT_DIR")
        if out:
            Path(out).mkdir(parents=True, exist_ok=True)
            (Path(out) / "workbench.png").write_bytes(shot)
        assert bright > 0.01 and moved > 1.0, (
            f"the viewer never showed the rollout's frames (colour share {bright:.4f}, change from the preview "
            f"{moved:.2f}); see {tmp_path}"
        )
        # A hang guard, not a speed check: beside a training run the rollout took over 240 s here.
        browser.wait_js("document.body.innerText.includes('saved:')", 480, "the rollout to finish and be saved")
        latest = rec_dir / "run.rrd"
        verify_recording(latest)
        assert {"/cctv/NW", "/plan/waypoints", "/plan/shelves"} <= recording_entities(latest)
        # nothing the workbench or its embedded viewer loads comes from anywhere but this machine
        away = browser.off_machine()
        assert not away, f"requests that left the machine: {away[:10]}"
        # results to take away, and a reload that keeps the tab's state (its id is in the URL)
        browser.wait_js("document.body.innerText.includes('Record (JSON)')", 30, "the download buttons")
        url = browser.js("location.href")
        assert "session=" in url, url
        name = browser.js("document.body.innerText.match(/Current scenario: (\\S+)/)[1]")
        browser.reload("document.body.innerText.includes('Current scenario')")
        assert browser.js("location.href") == url
        browser.wait_js(f"document.body.innerText.includes('Current scenario: {name}')", 60, f"{name} after the reload")
        # ... and its page (in the URL too): the Rollout page, not the first one
        browser.wait_js(
            "document.body.innerText.includes('The policy drives')", 30, "the Rollout page after the reload"
        )
        browser.wait_js("document.body.innerText.includes('Earlier rollouts (1)')", 60, "the run history")
        # Run pressed twice in a row starts one rollout; Stop ends it, and the page says so
        browser.wait_js(f"!!{browser.find_js('button', 'Run', enabled=True)}", 60, "the Run button")
        browser.js(
            f"(() => {{ const b = {browser.find_js('button', 'Run', enabled=True)}; b.click(); b.click(); return true; }})()"
        )
        browser.wait_js(
            "document.body.innerText.includes('Stop the rollout')", 90, "the running rollout in the sidebar"
        )
        browser.click("button", "Stop the rollout", timeout=30)
        browser.wait_js("document.body.innerText.includes('Stopped')", 120, "the stopped rollout's outcome")
        browser.wait_js("document.body.innerText.includes('Earlier rollouts (2)')", 120, "the history of two rollouts")
        time.sleep(3)
        assert "Earlier rollouts (3)" not in browser.js("document.body.innerText")  # the second click did nothing
        history = (rec_dir / "history.jsonl").read_text().splitlines()
        assert len(history) == 2 and "Stopped" in history[-1]
        # a page switch keeps the scenario
        browser.click("label", "Scenario", prefix=True)
        browser.wait_js("document.body.innerText.includes('Target object')", 60, "the Scenario page")
        assert f"Current scenario: {name}" in browser.js("document.body.innerText")
        # the embedded viewer's usage analytics are off (its own setting, in its origin's localStorage), so it
        # sends nothing and shows no first-visit notice
        browser.click("label", "Rollout", prefix=True)
        src = browser.wait_js(
            "([...document.querySelectorAll('iframe')].find(e => e.src.includes('url=rerun')) || {}).src",
            60,
            "the viewer",
        )
        # on the other loopback name than the page, so the browser draws it in a process of its own
        # (processes.embed_host): on the page's own site the page's updates held up its first frames
        origin = browser.js(f"new URL({src!r}).origin")
        assert origin.startswith("http://localhost:"), src
        # the browser runs that frame in a process of its own, so gives it a debugging session of its own; its
        # storage is partitioned by the page's site, so the setting is read inside it
        config, deadline = None, time.monotonic() + 60
        while config is None and time.monotonic() < deadline:
            config = browser.frame_js(origin, "localStorage.getItem('rerun_config')")
            time.sleep(0.5)
        assert config is not None, (
            f"no out-of-process frame of {origin} with the viewer's settings: {browser.frame_sessions}"
        )
        assert json.loads(config)["analytics_enabled"] is False, config
    finally:
        if browser is not None:
            browser.close()
        app.terminate()
        try:
            log, _ = app.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            app.kill()
            log = ""
        (tmp_path / "streamlit.log").write_text(log or "")
