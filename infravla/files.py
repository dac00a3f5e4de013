"""Writing files so that no reader ever sees half of one: the one home of the atomic write.

Everything goes to a temporary file beside the target (same folder, so the rename stays on one file
system), which replaces the target only when complete; on any failure the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path


class AtomicFile:
    """An atomic write that spans calls (a recording streamed over a whole rollout): write to ``tmp``,
    then ``commit()`` puts it in place of ``path``, or ``discard()`` drops it. ``tmp_dir`` keeps the
    temporary file in another folder of the same file system (a dataset's ``.partial``, which a resumed
    run clears of what a killed one left)."""

    def __init__(self, path: str | Path, tmp_dir: str | Path | None = None):
        self.path = Path(path)
        if tmp_dir is not None:
            Path(tmp_dir).mkdir(parents=True, exist_ok=True)
        self.tmp = _temp_name(self.path, folder=None if tmp_dir is None else Path(tmp_dir))

    def commit(self) -> Path:
        os.replace(self.tmp, self.path)
        return self.path

    def discard(self) -> None:
        if self.tmp.exists():
            self.tmp.unlink()


@contextlib.contextmanager
def atomic_path(path: str | Path, tmp_dir: str | Path | None = None) -> Iterator[Path]:
    """``with atomic_path(p) as tmp: write tmp`` -> ``p`` holds the result, or is untouched on failure."""
    f = AtomicFile(path, tmp_dir)
    try:
        yield f.tmp
        f.commit()
    finally:
        f.discard()


def _temp_name(path: Path, what: str = "tmp", folder: Path | None = None) -> Path:
    name = f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:6]}.{what}"
    return folder / name if folder is not None else path.with_name(name)


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """``with atomic_dir(d) as tmp: fill the folder tmp`` -> ``d`` is replaced whole by it, or left as it
    was on any failure (a folder that is a pure function of its inputs, rebuilt: a recovery dataset)."""
    path = Path(path)
    tmp = _temp_name(path)
    tmp.mkdir(parents=True)
    try:
        yield tmp
        old = _temp_name(path, "old") if path.exists() else None
        if old is not None:
            os.replace(path, old)  # two renames: a reader sees the old folder or the new one
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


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
