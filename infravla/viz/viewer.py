"""A live Rerun viewer for the workbench: the ``rerun`` CLI's gRPC server and web viewer, in a child process.

Why a child process and not ``rr.serve_web_viewer``: the CLI takes a bind address (the Python helpers
listen on every interface), a memory limit for the server's buffer, and dies with its parent's handle
instead of with a garbage-collected stream object. Both servers bind to 127.0.0.1 unless the caller
deliberately passes another host.
"""

from __future__ import annotations

import atexit
import os
import queue
import re
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import quote

from infravla.errors import UserError
from infravla.viz.processes import embed_host, free_port, port_in_use, reachable_host, rss_mb
from infravla.viz.processes import rerun_cli as _rerun_cli

DEFAULT_HOST = "127.0.0.1"
DEFAULT_MEMORY_LIMIT = "512MiB"  # the server's buffer for late-joining viewers; older messages are dropped


def _die_with_parent() -> None:
    """In the child: get SIGTERM when the parent dies, so a killed app leaves no server behind (Linux)."""
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


_spawn_requests: queue.Queue = queue.Queue()
_spawner: threading.Thread | None = None
_spawner_lock = threading.Lock()


def _spawn_loop() -> None:
    while True:
        args, kwargs, box, done = _spawn_requests.get()
        try:
            box.append(subprocess.Popen(*args, **kwargs))
        except Exception as e:  # handed back to the caller
            box.append(e)
        done.set()


def _popen(*args, **kwargs) -> subprocess.Popen:
    """Popen from one permanent thread: PR_SET_PDEATHSIG fires when the *thread* that forked the child
    ends, and Streamlit runs every script rerun in a new thread."""
    global _spawner
    with _spawner_lock:
        if _spawner is None:
            _spawner = threading.Thread(target=_spawn_loop, name="infravla-spawner", daemon=True)
            _spawner.start()
    box, done = [], threading.Event()
    _spawn_requests.put((args, kwargs, box, done))
    done.wait()
    if isinstance(box[0], Exception):
        raise box[0]
    return box[0]


class ViewerError(UserError, RuntimeError):
    """The live viewer cannot start (a port in use, ...): a UserError, still a RuntimeError for old callers."""


# What the web viewer's page would fetch from the internet: web fonts (the viewer draws its own with egui)
# and an analytics script. The page is served through ``_LocalPage``, which drops these tags, so a
# browser that opens the workbench sends nothing off this machine.
_EXTERNAL_TAGS = re.compile(
    r"<link[^>]*(?:fonts\.googleapis\.com|fonts\.gstatic\.com)[^>]*>|<script[^>]*src=\"https?://[^>]*>\s*</script>",
    re.IGNORECASE,
)
_HEAD = re.compile(r"<head(?:\s[^>]*)?>", re.IGNORECASE)
_HOP_HEADERS = {"connection", "keep-alive", "transfer-encoding", "content-length"}


# Run first on the viewer's page: its usage analytics off (the setting the viewer itself keeps in
# localStorage under "rerun_config", written as its Settings would), so it never sends any and shows no
# first-visit notice over the panels.
_ANALYTICS_OFF = """<script>
      try {
        const c = JSON.parse(localStorage.getItem("rerun_config") || "null") || {
          analytics_id: Array.from({ length: 32 }, () => Math.floor(Math.random() * 16).toString(16)).join(""),
          metadata: {},
        };
        c.analytics_enabled = false;
        localStorage.setItem("rerun_config", JSON.stringify(c));
      } catch (e) {}
    </script>"""


def local_page(html: str) -> str:
    """The web viewer's index page without the tags that load anything from another host, and with its
    analytics turned off before it starts."""
    html = _EXTERNAL_TAGS.sub("", html)
    head = _HEAD.search(html)
    if head is None:  # a page without a head: the script first, before whatever the page runs
        return _ANALYTICS_OFF + html
    return html[: head.end()] + "\n    " + _ANALYTICS_OFF + html[head.end() :]


class _LocalPage(ThreadingHTTPServer):
    """The web viewer's files, passed through from ``rerun --serve-web`` (on ``upstream``), with the index
    page made local (``local_page``) and an empty examples manifest, so the welcome screen fetches none."""

    daemon_threads = True

    def __init__(self, host: str, port: int, upstream: str):
        self.upstream = upstream
        self.recordings: Path | None = None  # .rrd files served under /recordings/ (``LiveViewer.replay_url``)
        super().__init__((host, port), _LocalPageHandler)


class _LocalPageHandler(BaseHTTPRequestHandler):
    def log_message(self, *args) -> None:  # quiet: the app's console is the user's
        pass

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        if path == "/examples_manifest.json":
            return self._send(200, "application/json", b"[]")
        if path.startswith("/recordings/"):
            return self._recording(urllib.parse.unquote(path[len("/recordings/") :]))
        try:
            with urllib.request.urlopen(self.server.upstream + self.path, timeout=30) as r:
                if path in ("/", "/index.html"):
                    return self._send(200, "text/html; charset=utf-8", local_page(r.read().decode()).encode())
                self.send_response(r.status)
                for k, v in r.headers.items():
                    if k.lower() not in _HOP_HEADERS:
                        self.send_header(k, v)
                body = r.read()
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)
        except urllib.error.HTTPError as e:
            self._send(e.code, "text/plain", str(e).encode())
        except (OSError, ValueError) as e:
            self._send(502, "text/plain", f"the Rerun web viewer did not answer: {e}".encode())

    def _recording(self, name: str) -> None:
        """A saved rollout for the viewer to open: a plain ``.rrd`` file name in the recordings folder."""
        root = self.server.recordings
        if root is None or "/" in name or "\\" in name or name.startswith(".") or not name.endswith(".rrd"):
            return self._send(404, "text/plain", b"no such recording")
        try:
            body = (root / name).read_bytes()
        except OSError:
            return self._send(404, "text/plain", b"no such recording")
        self._send(200, "application/octet-stream", body)

    def _send(self, code: int, ctype: str, body: bytes) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)


class LiveViewer:
    """``rerun --serve-web`` bound to ``host``; SDKs stream to ``uri``, browsers open ``url``.

    The browser gets the web viewer through a small pass-through server on ``web_port`` (``_LocalPage``),
    which serves the viewer's files with nothing on its page that loads from another host."""

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        grpc_port: int = 0,
        web_port: int = 0,
        memory_limit: str = DEFAULT_MEMORY_LIMIT,
        public_host: str | None = None,
        timeout_s: float = 30.0,
    ):
        self.host = host
        self.public_host = reachable_host(host, public_host)
        self.grpc_port = grpc_port or free_port(host)
        self.web_port = web_port or free_port(host)
        self._upstream_port = free_port("127.0.0.1")
        for p in (self.grpc_port, self.web_port):
            if port_in_use(host, p):  # the CLI would fail on a background thread; say it here
                raise ViewerError(f"port {p} on {host} is already in use: pick another port")
        self._log = tempfile.NamedTemporaryFile(prefix="infravla-rerun-", suffix=".log", delete=False)
        env = {**os.environ, "RERUN_ANALYTICS": "0"}
        self.proc = _popen(
            _rerun_cli()
            + [
                "--serve-web",
                "--bind",
                host,
                "--port",
                str(self.grpc_port),
                "--web-viewer-port",
                str(self._upstream_port),
                "--server-memory-limit",
                memory_limit,
            ],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        atexit.register(self.close)
        deadline = time.monotonic() + timeout_s
        while not (port_in_use(host, self.grpc_port) and port_in_use(host, self._upstream_port)):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise ViewerError(f"the Rerun viewer did not start: {Path(self._log.name).read_text()[-800:]}")
            time.sleep(0.1)
        self._page = _LocalPage(host, self.web_port, f"http://{reachable_host(host)}:{self._upstream_port}")
        threading.Thread(target=self._page.serve_forever, name="infravla-viewer-page", daemon=True).start()

    @property
    def uri(self) -> str:
        """Where SDKs stream to (``rr.GrpcSink(uri)``)."""
        return f"rerun+http://{self.public_host}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The web viewer page, already connected to this server."""
        return self.url_for(None)

    def url_for(self, page_host: str | None) -> str:
        """``url`` for embedding in a page opened at ``page_host``: on the other loopback name where that
        is this machine's (``processes.embed_host``), so the browser draws the viewer in a process of its own."""
        return self._page_url(self.uri, embed_host(self.public_host, page_host))

    def _page_url(self, data_url: str, host: str) -> str:
        """The web viewer's page on ``host`` opening ``data_url`` (a live stream or a file), with the local,
        empty examples manifest."""
        base = f"http://{host}:{self.web_port}"
        manifest = f"{base}/examples_manifest.json"
        return f"{base}/?url={quote(data_url, safe='')}&manifest_url={quote(manifest, safe='')}"

    def serve_recordings(self, folder: str | Path) -> None:
        """Let ``replay_url`` open the ``.rrd`` files of ``folder`` (file names only, nothing below it)."""
        self._page.recordings = Path(folder).resolve()

    def replay_url(self, recording: str | Path, page_host: str | None = None) -> str:
        """A web viewer page that opens the saved recording (in the folder given to ``serve_recordings``),
        for embedding in a page opened at ``page_host`` (see ``url_for``). The file comes from the viewer
        page's own origin, so no cross-origin request is needed."""
        host = embed_host(self.public_host, page_host)
        return self._page_url(f"http://{host}:{self.web_port}/recordings/{quote(Path(recording).name)}", host)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def rss_mb(self) -> float:
        return rss_mb(self.proc.pid)

    def close(self) -> None:
        page = getattr(self, "_page", None)
        if page is not None:
            self._page = None
            page.shutdown()
            page.server_close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self._log.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
