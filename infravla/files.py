"""Writing files so that no reader ever sees half of one: the one home of the atomic write.

Everything goes to a temporary file beside the target (same folder, so the rename stays on one file
system), which replaces the target only when complete; on any failure the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import json
import os
import uuid
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """``with atomic_path(p) as tmp: write tmp`` -> ``p`` holds the result, or is untouched on failure."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:6]}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` atomically; returns the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    return Path(path)


def json_text(obj, indent: int | None = 2) -> str:
    """``obj`` as the JSON files here are written: sorted keys, a final newline."""
    return json.dumps(obj, indent=indent, sort_keys=True) + "\n"


def atomic_write_json(path: str | Path, obj, indent: int | None = 2) -> Path:
    """``obj`` as JSON (``json_text``), written atomically."""
    return atomic_write(path, json_text(obj, indent))
