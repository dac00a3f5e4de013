"""The processes and ports the viewers and background jobs share: free loopback ports, the rerun
binary, a process's resident memory. The bottom of ``infravla.viz``: it imports nothing of the package."""

from __future__ import annotations

import shutil
import socket
import sys
from pathlib import Path

LOOPBACK = "127.0.0.1"
# The two names a browser has for this machine's loopback: two *sites* to a browser, one address.
LOOPBACK_NAMES = (LOOPBACK, "localhost")


def reachable_host(host: str, public_host: str | None = None) -> str:
    """The host name by which a client (a browser, or this process) reaches a server bound to ``host``:
    ``public_host`` if given, else ``host``, with the wildcard 0.0.0.0 (every interface) read as this
    machine's loopback."""
    return public_host or (host if host != "0.0.0.0" else LOOPBACK)


def embed_host(host: str, page_host: str | None) -> str:
    """The host name for a page that the workbench embeds (the Rerun viewer, the 3D scene) and that is
    served from ``host``, in a page opened at ``page_host``: the other loopback name when both are this
    machine's loopback, else ``host``.

    Why: a browser gives each site (scheme and host, not the port) its own renderer process. On the page's
    own site the embedded viewer's drawing and the Streamlit page's updates share one main thread; in
    software WebGL (headless Chromium) the first frames of a rollout then came 3.0-7.2 s after Run, and
    0.4-0.7 s from the other name (``infravla bench workbench-browser``, 2026-12-21)."""
    if host in LOOPBACK_NAMES and page_host in LOOPBACK_NAMES:
        return LOOPBACK_NAMES[1 - LOOPBACK_NAMES.index(page_host)]
    return host


def free_port(host: str = LOOPBACK) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def port_in_use(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((reachable_host(host), port)) == 0


def rerun_cli() -> list[str]:
    """The rerun binary itself (the ``rerun`` script is a Python wrapper whose child would outlive a
    terminate), else whatever ``rerun`` is on the path."""
    try:
        import rerun_cli as _pkg  # lazy: only where a rerun process is started

        exe = Path(_pkg.__file__).parent / "rerun"
        if exe.exists():
            return [str(exe)]
    except ImportError:
        pass
    exe = Path(sys.executable).parent / "rerun"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("rerun")
    if found:
        return [found]
    return [sys.executable, "-m", "rerun"]


def rss_mb(pid: int | str = "self") -> float:
    """Resident memory of a process in MiB (Linux /proc)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")
