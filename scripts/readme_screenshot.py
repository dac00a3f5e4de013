"""The README's workbench picture: the Rollout page after a finished rollout of the default checkpoint on
the default scenario, in headless Chromium (``apt-get install -y chromium``), the app started as the
README says. About two minutes.

    python scripts/readme_screenshot.py [--out docs/images/workbench-rollout.jpg]
"""

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from infravla.viz.browser import Browser, start_workbench, wait_http
from infravla.viz.processes import free_port

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "docs/images/workbench-rollout.jpg"))
    ap.add_argument("--width", type=int, default=1200, help="the picture's width in pixels")
    a = ap.parse_args()
    port, cdp = free_port(), free_port()
    with tempfile.TemporaryDirectory() as tmp:
        app = start_workbench(port, Path(tmp) / "recordings", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        browser = None
        try:
            wait_http(f"http://127.0.0.1:{port}/_stcore/health", 90, "the workbench")
            browser = Browser(cdp)
            browser.send("Page.enable")
            browser.send(
                "Emulation.setDeviceMetricsOverride", width=1400, height=1250, deviceScaleFactor=1, mobile=False
            )
            browser.send("Page.navigate", url=f"http://127.0.0.1:{port}/")
            browser.wait_js("document.body && document.body.innerText.includes('InfraVLA Workbench')", 90, "the app")
            browser.click("label", "Rollout", prefix=True)
            time.sleep(25)  # the viewer loads and draws the scenario's preview
            browser.click("button", "Run", timeout=120, enabled=True)
            browser.wait_js("document.body.innerText.includes('saved:')", 300, "the rollout to finish")
            time.sleep(20)  # the viewer, drawn with the CPU, catches up with the last steps
            browser.js("window.scrollTo(0, 0)")
            time.sleep(2)
            img = cv2.imdecode(np.frombuffer(browser.screenshot(), np.uint8), cv2.IMREAD_COLOR)
        finally:
            if browser is not None:
                browser.close()
            app.terminate()
            app.wait(30)
    h, w = img.shape[:2]
    img = cv2.resize(img, (a.width, round(h * a.width / w)), interpolation=cv2.INTER_AREA)
    cv2.imwrite(a.out, img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"{a.out}: {img.shape[1]}x{img.shape[0]}")


if __name__ == "__main__":
    main()
