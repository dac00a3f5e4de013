"""Training configurations as files: a shipped name (``infravla/configs/NAME.json``) or a path, and
``"extends": "OTHER"`` to start from another configuration instead of repeating its fields.

The resolved document is the parent's (itself resolved), then the child's fields over it; an object field
(``policy``) is merged key by key, so a child adds one switch without restating the others. ``about``
is never inherited (each file says what it is), and ``extends`` names a shipped configuration or a file
relative to the extending one.
"""

from __future__ import annotations

from pathlib import Path

from infravla.errors import ConfigError, read_json

SHIPPED = Path(__file__).resolve().parents[1] / "configs"
MAX_DEPTH = 8


def config_path(name_or_path: str | Path, relative_to: Path | None = None) -> Path:
    """A configuration file: an existing path (relative to ``relative_to``'s folder, if given), else a shipped name."""
    p = Path(name_or_path)
    for candidate in ([relative_to.parent / p] if relative_to is not None else []) + [p]:
        if candidate.is_file():
            return candidate
    shipped = SHIPPED / f"{name_or_path}.json"
    if shipped.is_file():
        return shipped
    names = ", ".join(sorted(f.stem for f in SHIPPED.glob("*.json")))
    raise ConfigError(f"{name_or_path!r}: no such config file, nor a shipped config name (shipped: {names})")


def resolve(name_or_path: str | Path, _chain: tuple[Path, ...] = ()) -> dict:
    """The configuration's JSON object with its ``extends`` chain applied (see the module's docstring)."""
    path = config_path(name_or_path, _chain[-1] if _chain else None).resolve()
    if path in _chain:
        raise ConfigError(f"{path}: extends itself through {' -> '.join(p.stem for p in _chain + (path,))}")
    if len(_chain) >= MAX_DEPTH:
        raise ConfigError(f"{path}: extends more than {MAX_DEPTH} configurations deep")
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: must be a JSON object of training config fields, got {type(doc).__name__}")
    parent = doc.pop("extends", None)
    if parent is None:
        return doc
    if not isinstance(parent, str) or not parent:
        raise ConfigError(f"{path}: extends: must name a configuration, got {parent!r}")
    base = {k: v for k, v in resolve(parent, _chain + (path,)).items() if k != "about"}
    for k, v in doc.items():
        base[k] = {**base[k], **v} if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return base
