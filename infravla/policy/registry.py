"""Loading a policy by name, wherever a command or the workbench takes one.

A name is, in this order:

- ``package.module:factory`` or ``package.module:factory(key=value, ...)``: the callable ``factory``
  of an importable module (the current folder is importable), called with the keyword arguments
  (Python literals: numbers, strings, booleans, None, lists), returning a policy;
- an entry point name in the group ``infravla.policies`` (a package declares
  ``[project.entry-points."infravla.policies"] my-policy = "my_pkg.policies:make"``);
- a file ``*.onnx`` written by ``infravla export`` (run with onnxruntime);
- a shipped checkpoint's name (``infravla checkpoints``) or a checkpoint folder.
"""

from __future__ import annotations

import ast
import importlib
import re
import sys
from importlib.metadata import entry_points
from pathlib import Path

from infravla.errors import UserError
from infravla.policy.protocol import Described, PolicyError, check_policy

GROUP = "infravla.policies"
_FACTORY = re.compile(r"^(?P<module>[A-Za-z_][\w.]*):(?P<attr>[A-Za-z_]\w*)(?:\((?P<args>.*)\))?$", re.S)


def factory_arguments(text: str, name: str) -> dict:
    """``key=value, ...`` as keyword arguments (values as Python literals; a bare word is a string)."""
    if not text.strip():
        return {}
    try:
        call = ast.parse(f"f({text})", mode="eval").body
    except SyntaxError:
        raise PolicyError(f"policy {name}: cannot read the arguments {text!r} (write key=value, ...)") from None
    if not isinstance(call, ast.Call) or call.args:
        raise PolicyError(f"policy {name}: arguments must be key=value pairs, got {text!r}")
    out = {}
    for kw in call.keywords:
        if kw.arg is None:
            raise PolicyError(f"policy {name}: arguments must be key=value pairs, got {text!r}")
        if isinstance(kw.value, ast.Name):  # model=small reads as the string "small"
            out[kw.arg] = kw.value.id
            continue
        try:
            out[kw.arg] = ast.literal_eval(kw.value)
        except ValueError:
            raise PolicyError(f"policy {name}: {kw.arg}= must be a literal (number, string, list, ...)") from None
    return out


def _call_factory(fn, kwargs: dict, name: str):
    if not callable(fn):
        raise PolicyError(f"policy {name}: {type(fn).__name__} is not callable (expected a factory returning a Policy)")
    try:
        obj = fn(**kwargs)
    except UserError as e:
        raise PolicyError(f"policy {name}: {e}") from None
    except Exception as e:  # noqa: BLE001 - the user's factory failed: say so in one line, exit 2
        raise PolicyError(f"policy {name}: the factory raised {type(e).__name__}: {e}") from None
    return check_policy(obj, name)


def _from_factory(name: str, m: re.Match) -> Described:
    module, attr = m.group("module"), m.group("attr")
    kwargs = factory_arguments(m.group("args") or "", name)
    if "" not in sys.path and str(Path.cwd()) not in sys.path:
        sys.path.insert(0, str(Path.cwd()))  # examples.my_policy:make from the project folder, as python -m does
    try:
        mod = importlib.import_module(module)
    except Exception as e:  # noqa: BLE001 - an import that fails is the user's module's error
        raise PolicyError(f"policy {name}: cannot import {module}: {type(e).__name__}: {e}") from None
    if not hasattr(mod, attr):
        raise PolicyError(f"policy {name}: module {module} has no {attr}")
    return Described(_call_factory(getattr(mod, attr), kwargs, name), name, _meta_of(mod, attr))


def _meta_of(mod, attr) -> dict:
    """A factory may say which task its policy is for (``factory.task = "spatial"``)."""
    task = getattr(getattr(mod, attr), "task", None)
    return {"task": task} if task in ("semantic", "spatial") else {}


def plugin_names() -> dict[str, str]:
    """The installed entry points of the group ``infravla.policies``: name -> ``module:attr``."""
    return {ep.name: ep.value for ep in entry_points(group=GROUP)}


def load(name: str) -> Described:
    """The policy ``name`` refers to (module docstring), or a one-line UserError naming what is wrong."""
    name = str(name)
    m = _FACTORY.match(name.strip())
    if m:
        return _from_factory(name, m)
    eps = {ep.name: ep for ep in entry_points(group=GROUP)}
    if name in eps:
        try:
            fn = eps[name].load()
        except Exception as e:  # noqa: BLE001
            raise PolicyError(f"policy {name}: cannot load the entry point {eps[name].value}: {e}") from None
        return Described(_call_factory(fn, {}, name), name, {"task": getattr(fn, "task", None)})
    if name.endswith(".onnx"):
        from infravla.policy.onnx import OnnxPolicy

        if not Path(name).is_file():
            raise PolicyError(f"policy {name}: no such file")
        p = OnnxPolicy(name)
        return Described(p, name, {"task": p.task} if p.task else {})
    from infravla.policy.agent import InfraVLAAgent
    from infravla.policy.checkpoint import load_policy

    model, meta = load_policy(name)
    return Described(InfraVLAAgent(model), name, meta)


def as_policy(obj, name: str | None = None) -> Described:
    """Anything a caller holds as a policy, as a ``Described`` one: a ``Described`` stays itself, an
    ``InfraVLAPolicy`` model (the package's own callers) gets its agent, any other object must follow the
    protocol."""
    if isinstance(obj, Described):
        return obj
    from infravla.policy.agent import InfraVLAAgent
    from infravla.policy.modeling_infravla import InfraVLAPolicy

    if isinstance(obj, InfraVLAPolicy):
        return Described(InfraVLAAgent(obj), name or "InfraVLAPolicy")
    return Described(check_policy(obj, name or type(obj).__name__), name or type(obj).__name__)
