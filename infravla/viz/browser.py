"""A minimal Chrome DevTools Protocol driver (headless Debian chromium, ``apt-get install -y chromium``):
the real-browser test and ``infravla bench workbench-browser`` drive the workbench with it.

Headless, WebGPU crashes the Rerun viewer while WebGL on SwiftShader (software) works, hence the flags.
"""

from __future__ import annotations

import base64
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlsplit

import cv2
import numpy as np

from infravla.viz.processes import LOOPBACK_NAMES

APP = Path(__file__).resolve().parents[2] / "workbench" / "app.py"  # in a repository clone
# URL schemes that stay inside the browser; hosts in processes.LOOPBACK_NAMES are this machine.
IN_BROWSER = ("data", "blob", "about", "chrome-extension")

SCREENCAST_WIDTH = 800  # px: the width of the frames ``Browser.frames`` returns

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--window-size=1600,1300",
]


def on_machine(url: str) -> bool:
    """Whether a request to ``url`` stays on this machine: in the browser, or to a loopback name."""
    parts = urlsplit(url)
    return parts.scheme in IN_BROWSER or parts.hostname in LOOPBACK_NAMES


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def wait_http(url: str, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        time.sleep(0.3)
    raise TimeoutError(f"{what} did not answer at {url} within {timeout:.0f} s")


def start_workbench(port: int, recordings: str | Path, **popen) -> subprocess.Popen:
    """``streamlit run workbench/app.py`` headless on ``port`` with its recordings in ``recordings``, as
    the README starts it (from the clone's root); ``popen`` sets where its output goes."""
    return subprocess.Popen(
        [sys.executable, "-m", "streamlit", "run", str(APP.relative_to(APP.parents[1])), "--server.headless", "true",
         "--server.port", str(port), "--", "--recordings", str(recordings)],
        cwd=APP.parents[1],
        env={**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "2")},
        **popen,
    )  # fmt: skip


def decode(image) -> np.ndarray:
    """BGR pixels of a PNG or JPEG (bytes); an array is returned as it is."""
    return image if isinstance(image, np.ndarray) else cv2.imdecode(np.frombuffer(image, np.uint8), cv2.IMREAD_COLOR)


def crop(image, rect: dict, scale: float = 1.0) -> np.ndarray:
    """The BGR pixels of a viewport image (PNG or JPEG bytes, or decoded) inside ``rect`` (CSS pixels, as
    ``viewer_rect``); ``scale``: the image's pixels per CSS pixel."""
    img = decode(image)
    x0, y0 = max(0, int(rect["x"] * scale)), max(0, int(rect["y"] * scale))
    return img[y0 : int((rect["y"] + rect["height"]) * scale), x0 : int((rect["x"] + rect["width"]) * scale)]


def drawn(img: np.ndarray) -> bool:
    """Whether a frame region shows a drawn page (text, panels) rather than a blank, still-loading one."""
    if img.size == 0:
        return False
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return float((np.abs(grey.astype(np.int16) - int(np.median(grey))) > 24).mean()) > 0.01


def colour_share(png) -> float:
    """Share of a screenshot's pixels (PNG bytes or a BGR array) in saturated colour. The viewer's own screens (welcome, waiting) are
    grey; the rollout's ceiling views and plan view carry the coloured objects, paths and waypoints."""
    hsv = cv2.cvtColor(decode(png), cv2.COLOR_BGR2HSV)
    return float(((hsv[..., 1] > 80) & (hsv[..., 2] > 60)).mean())


class Browser:
    def __init__(self, port: int):
        from websockets.sync.client import connect

        self.profile = tempfile.mkdtemp(prefix="infravla-chromium-")
        self.proc = subprocess.Popen(
            [chromium(), *FLAGS, f"--user-data-dir={self.profile}", f"--remote-debugging-port={port}", "about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wait_http(f"http://127.0.0.1:{port}/json/version", 30, "chromium")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json") as r:
            page = next(t for t in json.load(r) if t["type"] == "page")
        self.ws = connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=20)
        self._ids = itertools.count(1)
        self.events: list[dict] = []  # CDP events seen while waiting for replies (Network.* once enabled)
        self.frame_sessions: dict[str, str] = {}  # CDP session -> URL of each out-of-process frame (``watch_network``)

    def _post(self, method: str, session: str | None = None, **params) -> int:
        i = next(self._ids)
        self.ws.send(
            json.dumps({"id": i, "method": method, "params": params, **({"sessionId": session} if session else {})})
        )
        return i

    def watch_network(self) -> None:
        """Record every request of the page and of its frames in processes of their own (the embedded
        viewers are on another site, so out of the page's process): each such frame is held at its start
        until its requests are watched too."""
        self.send("Network.enable")
        self.send("Target.setAutoAttach", autoAttach=True, waitForDebuggerOnStart=True, flatten=True)

    def _attached(self, msg: dict) -> None:
        """A frame of another process has started (``watch_network``): watch it and its own frames, then let it run."""
        session = msg["params"]["sessionId"]
        self.frame_sessions[session] = msg["params"]["targetInfo"]["url"]
        self._post("Network.enable", session)
        self._post("Target.setAutoAttach", session, autoAttach=True, waitForDebuggerOnStart=True, flatten=True)
        self._post("Runtime.runIfWaitingForDebugger", session)

    def send(self, method: str, session: str | None = None, **params):
        """Send a command (to the page, or to an out-of-process frame's ``session``) and wait for its reply."""
        i = self._post(method, session, **params)
        while True:
            msg = json.loads(self.ws.recv(timeout=60))
            if "method" in msg:
                self.events.append(msg)
                if msg["method"] == "Target.attachedToTarget":
                    self._attached(msg)
                elif msg["method"] == "Target.detachedFromTarget":
                    self.frame_sessions.pop(msg["params"].get("sessionId"), None)
            if msg.get("id") == i and msg.get("sessionId") == session:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def js(self, expr: str, session: str | None = None):
        r = self.send("Runtime.evaluate", session, expression=expr, returnByValue=True, awaitPromise=True)
        return r.get("result", {}).get("value")

    def frame_js(self, origin: str, expr: str):
        """``js`` inside the out-of-process frame of ``origin`` (its own storage, which the browser keeps apart
        from a page of that origin opened on its own); None if no such frame runs."""
        for session in list(self.frame_sessions):
            try:
                if self.js("location.origin", session) == origin:
                    return self.js(expr, session)
            except RuntimeError:  # a frame that went away meanwhile
                self.frame_sessions.pop(session, None)
        return None

    def wait_js(self, expr: str, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                v = self.js(expr)
            except RuntimeError as e:  # the page is navigating (a reload): ask again once it has loaded
                if "navigated" not in str(e) and "context" not in str(e).lower():
                    raise
                v = None
            if v:
                return v
            time.sleep(0.5)
        raise TimeoutError(f"waited {timeout:.0f} s for {what}")

    @staticmethod
    def find_js(selector: str, text: str, prefix: bool = False, enabled: bool = False) -> str:
        """A JS expression: the first element matching ``selector`` whose text is ``text`` (or starts with it)."""
        test = f"e.innerText.trim().startsWith({text!r})" if prefix else f"e.innerText.trim() === {text!r}"
        if enabled:
            test += " && !e.disabled"
        return f"[...document.querySelectorAll({selector!r})].find(e => e.innerText && {test})"

    def reload(self, ready_js: str, timeout: float = 90) -> None:
        """Reload the page and wait until the new document satisfies ``ready_js``: the old one is marked
        first, since the reload starts only once every frame has unloaded (a busy viewer takes seconds) and
        the old document would pass the check meanwhile."""
        self.js("window.__infravla_old_document = true")
        self.send("Page.reload")
        self.wait_js(f"!window.__infravla_old_document && document.body && ({ready_js})", timeout, "the reload")

    def click(self, selector: str, text: str, timeout: float = 60, prefix: bool = False, enabled: bool = False):
        """Wait for that element (``find_js``) and click it: a page entry, a button, an expander."""
        found = self.find_js(selector, text, prefix, enabled)
        self.wait_js(
            f"(() => {{ const e = {found}; if (e) {{ e.click(); return true; }} return false; }})()", timeout, text
        )

    def viewer_rect(self) -> dict | None:
        """The embedded Rerun viewer's frame, scrolled into view: its rectangle for ``screenshot(clip=...)``."""
        return self.js(
            """(() => { const f = [...document.querySelectorAll('iframe')].find(e => e.src.includes('url=rerun'));
                        if (!f) return null; f.scrollIntoView(); const r = f.getBoundingClientRect();
                        return {x: r.x, y: r.y, width: r.width, height: r.height}; })()"""
        )

    def screenshot(self, clip: dict | None = None) -> bytes:
        params = {"format": "png"}
        if clip:
            params["clip"] = {**clip, "scale": 1}
        return base64.b64decode(self.send("Page.captureScreenshot", **params)["data"])

    def start_screencast(self) -> None:
        """Frames as the page's compositor draws them (``frames``), each with the time it was drawn: unlike
        ``screenshot``, watching this way forces no extra frame on a page that draws with the CPU."""
        self.events = [e for e in self.events if e.get("method") != "Page.screencastFrame"]
        # small JPEG frames: encoding full-size PNGs cost the CPU-drawn page time of its own
        self.send("Page.startScreencast", format="jpeg", quality=80, maxWidth=SCREENCAST_WIDTH, everyNthFrame=1)

    def frames(self) -> list[tuple[float, np.ndarray, float]]:
        """The screencast frames drawn since the last call, as (wall-clock time drawn, the viewport's BGR
        pixels, their scale: frame pixels per CSS pixel), each acknowledged so the browser sends the next."""
        self.send("Runtime.evaluate", expression="0")  # collects the events that arrived meanwhile
        got = [e for e in self.events if e.get("method") == "Page.screencastFrame"]
        self.events = [e for e in self.events if e.get("method") != "Page.screencastFrame"]
        out = []
        for e in got:
            p = e["params"]
            self.send("Page.screencastFrameAck", sessionId=p["sessionId"])
            m = p["metadata"]
            img = decode(base64.b64decode(p["data"]))
            out.append((float(m["timestamp"]), img, img.shape[1] / float(m["deviceWidth"])))
        return out

    def stop_screencast(self) -> None:
        self.send("Page.stopScreencast")

    def requested_urls(self) -> list[str]:
        """Every URL the page and its frames asked for since ``watch_network``."""
        return [e["params"]["request"]["url"] for e in self.events if e["method"] == "Network.requestWillBeSent"]

    def off_machine(self) -> list[str]:
        """The requested URLs (``requested_urls``) that went anywhere but this machine, each once."""
        return sorted({u for u in self.requested_urls() if not on_machine(u)})

    def close(self) -> None:
        try:
            self.ws.close()
        finally:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            shutil.rmtree(self.profile, ignore_errors=True)
