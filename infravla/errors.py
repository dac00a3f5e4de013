"""One error path for bad input.

Every mistake a user can make (a malformed scenario, checkpoint, dataset or config file, a bad command
line value, an output path that cannot be written) raises a subclass of :class:`UserError`. The command
line catches ``UserError`` once and prints ``infravla: error: <message>`` with exit code 2; any other
exception is a bug and keeps its traceback. ``UserError`` is a ``ValueError``, so callers that catch
``ValueError`` keep working.

The helpers below are shared by the configuration dataclasses (their ``__post_init__``) and the file
readers: a type check of a dataclass's fields against its annotations, range checks, and a JSON reader
that turns every way a file can be unreadable into one sentence.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import types
import typing
from pathlib import Path


class UserError(ValueError):
    """Bad input from the user: the message names the file and the field where there is one."""


class ConfigError(UserError):
    """An invalid configuration value (``field: reason``)."""


# --- showing values -----------------------------------------------------------------------------
def show(v) -> str:
    """A short repr for messages: a 400-digit integer is not printed whole."""
    if isinstance(v, int) and not isinstance(v, bool):
        try:
            s = str(v)
        except ValueError:  # beyond Python's int-to-str digit limit
            return f"an integer of about {int(v.bit_length() * 0.30103) + 1} digits"
        return s if len(s) <= 24 else f"an integer of {len(s.lstrip('-'))} digits"
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def is_finite(v) -> bool:
    """True for a real number that is finite as a float (a 400-digit integer is not)."""
    if not is_number(v):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


# --- checking dataclass fields ------------------------------------------------------------------
_NAMES = {
    bool: "true or false",
    int: "an integer",
    float: "a finite number",
    str: "a string",
    type(None): "null",
    list: "a list",
    dict: "an object",
    tuple: "a list",
}


def _expected(tp) -> str:
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_expected(a) for a in typing.get_args(tp))
    if origin is not None:
        return _NAMES.get(origin, getattr(origin, "__name__", str(origin)))
    if dataclasses.is_dataclass(tp):
        return f"a {tp.__name__} object"
    return _NAMES.get(tp, getattr(tp, "__name__", str(tp)))


def _matches(v, tp) -> bool:
    if tp is typing.Any:
        return True
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        return any(v == a and type(v) is type(a) for a in typing.get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return any(_matches(v, a) for a in typing.get_args(tp))
    if origin is not None:  # list[float], dict[str, int], tuple[...]: the container and its items
        args = typing.get_args(tp)
        if origin is list:
            return isinstance(v, list) and (not args or all(_matches(x, args[0]) for x in v))
        if origin is tuple:
            return isinstance(v, (tuple, list))
        if origin is dict:
            return isinstance(v, dict)
        return isinstance(v, origin)
    if tp is type(None):
        return v is None
    if tp is bool:
        return isinstance(v, bool)
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool)
    if tp is float:
        return is_finite(v)
    if dataclasses.is_dataclass(tp) and isinstance(v, dict):
        return True  # a nested config as read from a file: its own from_dict checks its fields
    if isinstance(tp, type):
        return isinstance(v, tp)
    return True  # an annotation this checker does not know: not its business


def check_types(obj, where: str = "") -> None:
    """Raise ConfigError naming the first field of the dataclass ``obj`` whose value does not match its
    annotation (``bool`` is not an integer, a float must be finite, ``X | None`` allows null)."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        tp = hints.get(f.name, typing.Any)
        if not _matches(v, tp):
            raise ConfigError(f"{where}{f.name}: {show(v)} is not {_expected(tp)}")


def check_dict_types(cls, d: dict, where: str = "") -> None:
    """The same check on a dict of ``cls``'s fields before ``cls(**d)`` is built (unknown keys are the
    class's own ``from_dict``'s business)."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in d and not _matches(d[f.name], hints.get(f.name, typing.Any)):
            tp = hints[f.name]
            raise ConfigError(f"{where}{f.name}: {show(d[f.name])} is not {_expected(tp)}")


def require(ok: bool, field: str, value, what: str) -> None:
    """Raise ``ConfigError("field: value what")`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"{field}: {show(value)} {what}")


def config_from_dict(cls, doc, where: str = ""):
    """``cls.from_dict(doc)`` for a config read from a file: the document must be a JSON object, every
    field must have its annotated type, and whatever ``from_dict`` or ``__post_init__`` rejects comes
    back as one ConfigError prefixed with ``where`` (a file name)."""
    prefix = f"{where}: " if where else ""
    if not isinstance(doc, dict):
        raise ConfigError(f"{prefix}must be a JSON object of {cls.__name__} fields, got {type(doc).__name__}")
    bad = sorted(str(k) for k in doc if not isinstance(k, str))
    if bad:
        raise ConfigError(f"{prefix}field names must be strings, got {bad[0]}")
    try:
        check_dict_types(cls, doc)
        return cls.from_dict(doc)
    except UserError as e:
        raise ConfigError(f"{prefix}{e}") from None
    except (TypeError, ValueError, OverflowError) as e:
        raise ConfigError(f"{prefix}{e}") from None


# --- reading JSON -------------------------------------------------------------------------------
def parse_json(data: bytes | str):
    """Parse a JSON document; raise UserError(reason) if it is not UTF-8 text, not valid JSON, nested
    too deeply or holds an integer too long to read."""
    if isinstance(data, (bytes, bytearray)):
        try:
            data = bytes(data).decode("utf-8-sig")
        except UnicodeDecodeError as e:
            raise UserError(
                f"is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); save it as UTF-8"
            ) from None
    try:
        return json.loads(data, parse_float=_parse_float, parse_constant=_parse_constant)
    except json.JSONDecodeError as e:
        raise UserError(f"is not valid JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    except RecursionError:
        raise UserError("cannot be read: its brackets are nested too deeply") from None
    except ValueError as e:  # an integer beyond Python's digit limit
        if "digits" in str(e):
            raise UserError(
                f"cannot be read: it holds an integer of more than {sys.get_int_max_str_digits()} digits"
            ) from None
        raise UserError(f"is not valid JSON ({e})") from None


class _Literal(float):
    """A float that overflowed (1e400 -> inf), shown in messages as written in the file."""

    def __new__(cls, value: float, text: str):
        self = super().__new__(cls, value)
        self.text = text
        return self

    def __repr__(self) -> str:
        return self.text


def _parse_constant(text: str) -> float:  # NaN, Infinity, -Infinity (Python's JSON extension)
    return _Literal(float(text.replace("Infinity", "inf")), text)


def _parse_float(text: str) -> float:
    v = float(text)
    return v if math.isfinite(v) else _Literal(v, text)


def read_json(path: str | Path, error: type[UserError] = UserError):
    """The JSON document in ``path``, or ``error("<path> <reason>")``."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise error(f"{p}: no such file") from None
    except IsADirectoryError:
        raise error(f"{p}: is a folder, not a file") from None
    except OSError as e:
        raise error(f"{p}: cannot read it ({e.strerror or e})") from None
    try:
        return parse_json(data)
    except UserError as e:
        raise error(f"{p} {e}") from None


# --- output paths -------------------------------------------------------------------------------
def nearest_existing(path: str | Path) -> tuple[Path, list[Path]]:
    """``path`` or its nearest ancestor that exists, and the missing folders below it (deepest first)."""
    p, missing = Path(path), []
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    return p, missing


def check_output_dir(path: str | Path, option: str = "--out") -> Path:
    """An output folder (made by the writer later): it, or its nearest existing ancestor, must be a folder."""
    anc, _ = nearest_existing(path)
    if anc.exists() and not anc.is_dir():
        raise UserError(f"{option} {path}: {anc} is a file, not a folder")
    return Path(path)


def check_writable_file(path: str | Path, option: str) -> Path:
    """Check, before any work starts, that a file can be written at ``path``: try it with an empty
    probe file next to it and remove the probe (and any folder made for it) again, so the check leaves
    nothing behind. The writer later creates the folders itself."""
    p = Path(path)
    if str(path) == "" or p.name in ("", ".", ".."):
        raise UserError(f"{option} {str(path)!r}: not a file name")
    if p.is_dir():
        raise UserError(f"{option} {p}: is a folder; give a file name")
    anc, made = nearest_existing(p.parent)
    if not anc.is_dir():
        raise UserError(f"{option} {p}: {anc} is a file, not a folder")
    probe = None
    try:
        for d in reversed(made):
            try:
                d.mkdir()
            except OSError as e:
                raise UserError(f"{option} {p}: cannot create the folder {d} ({e.strerror or e})") from None
        probe = p.parent / f".{p.name}.{os.getpid()}.probe"
        try:
            probe.touch(exist_ok=False)
        except OSError as e:
            probe = None
            raise UserError(f"{option} {p}: cannot write in {p.parent} ({e.strerror or e})") from None
    finally:
        if probe is not None and probe.exists():
            probe.unlink()
        for d in made:
            try:
                d.rmdir()
            except OSError:
                pass
    return p
