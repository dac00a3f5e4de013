"""Training scalars (train loss, learning rate, validation losses) in a Rerun recording, ``runs/X/train.rrd``.

The file is written as training goes (Rerun's file sink, flushed every ``flush_every`` steps and whenever a
validation loss arrives), so a run in progress can be followed with ``rerun runs/X/train.rrd``; the
``curve.json`` and ``curve.png`` written at the end stay the record of a finished run.

Entity paths: ``train/loss``, ``train/lr`` (and ``train/<name>`` for any other scalar), ``val/loss``,
``val/snippet_loss`` (``val_<name>`` becomes ``val/<name>``), all on the sequence timeline ``step``.
Written against rerun-sdk 0.46 (``rr.Scalars``, ``RecordingStream.set_time(..., sequence=)``).
"""

from __future__ import annotations

import math
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from typing import (
        Self,  # Python 3.11; annotations are not evaluated (3.10 runs this file)
    )

APP_ID = "infravla-train"
TIMELINE = "step"


def entity_path(name: str) -> str:
    """``loss`` -> ``train/loss``, ``lr`` -> ``train/lr``, ``val_loss`` -> ``val/loss``,
    ``val_snippet_loss`` -> ``val/snippet_loss``; a name with a slash is kept as it is."""
    if "/" in name:
        return name
    if name.startswith("val_"):
        return f"val/{name[4:]}"
    return f"train/{name}"


class ScalarLog:
    """``log(step, loss=..., lr=..., val_loss=...)`` per training step into a ``.rrd`` file; ``close()``
    (or a ``with`` block) flushes it and ends the recording. A finetune curve record logs as
    ``scalars.log(**rec)``."""

    def __init__(
        self, path: str | Path, application_id: str = APP_ID, recording_id: str | None = None, flush_every: int = 50
    ):
        import rerun as rr

        self.rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_every = max(1, int(flush_every))
        self.recording_id = recording_id or str(uuid.uuid4())
        self.rec = rr.RecordingStream(application_id, recording_id=self.recording_id)
        self.rec.save(str(self.path))
        self._since_flush = 0

    def log(self, step: int, **scalars) -> None:
        """Log the scalars (numbers; None is skipped) at ``step`` on the ``step`` timeline."""
        if self.rec is None:
            raise RuntimeError(f"{self.path}: the scalar log is closed")
        self.rec.set_time(TIMELINE, sequence=int(step))
        val = False
        for name, v in scalars.items():
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) and not hasattr(v, "__float__"):
                raise TypeError(f"{name}: a scalar must be a number, not {type(v).__name__}")
            v = float(v)
            if not math.isfinite(v):  # Rerun plots NaN as a gap; keep it (a diverged run shows as one)
                v = float("nan")
            self.rec.log(entity_path(name), self.rr.Scalars(v))
            val = val or name.startswith("val")
        self._since_flush += 1
        if val or self._since_flush >= self.flush_every:
            self.flush()

    def flush(self, timeout_s: float = 10.0) -> None:
        if self.rec is not None:
            self.rec.flush(timeout_sec=timeout_s)
            self._since_flush = 0

    def close(self) -> None:
        """Flush and end the recording (the file stays; closing twice is fine)."""
        if self.rec is None:
            return
        rec, self.rec = self.rec, None
        try:
            rec.flush(timeout_sec=30.0)
        finally:
            rec.disconnect()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
