"""Policy checkpoints: a folder with ``config.json`` and ``model.safetensors`` (never pickles).

Loading checks the weights against the config (every tensor present, none extra, every shape right)
and fails with a message that names the first mismatch, or the file that is corrupt.
"""

from __future__ import annotations

import json
from pathlib import Path

from infravla.errors import UserError, read_json, show
from infravla.files import atomic_path, json_text
from infravla.policy.configuration_infravla import InfraVLAConfig
from infravla.policy.modeling_infravla import InfraVLAPolicy

FORMAT = "infravla.policy/1"
SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints"


class CheckpointError(UserError, RuntimeError):
    """A checkpoint that cannot be found or read (a UserError; still a RuntimeError for old callers)."""


def save_policy(model: InfraVLAPolicy, out_dir: str | Path, meta: dict | None = None) -> Path:
    """Write the (LoRA-merged, if wrapped) policy atomically into ``out_dir``."""
    from safetensors.torch import save_file

    if hasattr(model, "merge_and_unload"):  # a peft wrapper: merge the adapters into the weights
        model = model.merge_and_unload()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    doc = {"format": FORMAT, "policy": model.cfg.to_dict(), "meta": meta or {}}
    # both written before either replaces its file, so weights and config change together
    with atomic_path(out / "model.safetensors") as tw, atomic_path(out / "config.json") as tc:
        save_file(state, str(tw), metadata={"format": FORMAT})
        tc.write_text(json_text(doc))
    return out


def resolve(name_or_path: str | Path) -> Path:
    """A shipped checkpoint's name or a folder path."""
    p = Path(name_or_path)
    if p.is_dir():
        return p
    shipped = SHIPPED / str(name_or_path)
    if (shipped / "config.json").exists():
        return shipped
    names = sorted(d.name for d in SHIPPED.iterdir() if (d / "config.json").exists()) if SHIPPED.exists() else []
    raise CheckpointError(
        f"no checkpoint {str(name_or_path)!r}: not a folder, nor a shipped name "
        f"(shipped: {', '.join(names) or 'none yet'})"
    )


def load_policy(name_or_path: str | Path) -> tuple[InfraVLAPolicy, dict]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    d = resolve(name_or_path)
    if not (d / "config.json").exists():
        raise CheckpointError(f"{d}: config.json is missing")
    try:
        doc = read_json(d / "config.json")
    except UserError as e:
        raise CheckpointError(f"{e}; the checkpoint is corrupt") from None
    if not isinstance(doc, dict):
        raise CheckpointError(
            f"{d / 'config.json'}: must be a JSON object with format, policy and meta, got {type(doc).__name__}"
        )
    if doc.get("format") != FORMAT:
        raise CheckpointError(f"{d / 'config.json'}: format {show(doc.get('format'))}, expected {FORMAT!r}")
    if "policy" not in doc:
        raise CheckpointError(f"{d / 'config.json'}: policy: is required")
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise CheckpointError(f"{d / 'config.json'}: meta: must be an object, got {type(meta).__name__}")
    try:
        cfg = InfraVLAConfig.from_dict(doc["policy"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{d / 'config.json'}: bad policy config: {e}") from None
    try:
        state = load_file(str(d / "model.safetensors"))
    except FileNotFoundError:
        raise CheckpointError(f"{d}: model.safetensors is missing") from None
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{d / 'model.safetensors'} is corrupt: {e}") from None
    model = InfraVLAPolicy(cfg)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        raise CheckpointError(
            f"{d}: weights do not match config.json: missing {missing[:3]}, unexpected {extra[:3]}"
            + (
                " (a CCTV policy's weights with use_cctv=false, or the reverse?)"
                if any("cctv" in k for k in missing + extra)
                else ""
            )
        )
    for k, v in expected.items():
        if state[k].shape != v.shape:
            raise CheckpointError(
                f"{d}: weight {k} has shape {tuple(state[k].shape)}, config.json implies {tuple(v.shape)}"
            )
    model.load_state_dict(state)
    return model.eval(), meta


def shipped_policies() -> list[dict]:
    """The policy checkpoints shipped inside the package: name, task and what each is."""
    rows = []
    for d in sorted(p for p in SHIPPED.iterdir() if p.is_dir()) if SHIPPED.exists() else []:
        if (d / "config.json").exists():
            doc = json.loads((d / "config.json").read_text())
            meta = doc.get("meta", {})
            rows.append(
                {
                    "name": d.name,
                    "task": meta.get("task"),
                    "use_cctv": bool(doc.get("policy", {}).get("use_cctv")),
                    "instruction_vocabulary": list(doc.get("policy", {}).get("instruction_vocabulary", [])),
                    "about": meta.get("description") or meta.get("train", {}).get("about", ""),
                }
            )
    return rows
