"""InfraVLA checkpoints as ONNX files, and an ``infravla.Policy`` that runs one with onnxruntime.

``export_onnx`` traces the merged policy with torch's exporter (``dynamo=True``) at batch 1, inputs
``onboard`` (1, s, s, 3) uint8, ``goal`` (1, 9), ``instruction`` (1, 384) float32 and ``cctv``
(1, N, S, S, 3) uint8, output ``waypoints`` (1, H, 4), and stores the policy's spec and task in the
file's metadata, so the file alone is a policy: ``--checkpoint model.onnx`` anywhere one is taken.
The optional extra ``infravla[onnx]`` installs onnx, onnxscript and onnxruntime.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from infravla.files import atomic_path
from infravla.policy.inputs import GOAL_FEATURES, observation_inputs
from infravla.policy.protocol import Observation, PolicyError, PolicySpec

INPUTS = ("onboard", "goal", "instruction", "cctv")


def _need(module: str):
    try:
        return __import__(module)
    except ImportError:
        raise PolicyError(f"{module} is not installed: pip install 'infravla[onnx]'") from None


def export_onnx(model, path: str | Path, task: str | None = None) -> Path:
    """Write ``model`` (an InfraVLAPolicy) to ``path`` as ONNX with its spec in the metadata; atomic."""
    import torch

    onnx = _need("onnx")
    _need("onnxscript")
    from infravla.policy.agent import InfraVLAAgent

    model = model.eval()
    model.ground(torch.zeros(1, 384))  # the grounding vocabulary's embeddings: computed now, constants in the graph
    spec = InfraVLAAgent(model).spec
    cfg = model.cfg

    class Batch1(torch.nn.Module):  # the four inputs as positional tensors, always given
        def __init__(self, m):
            super().__init__()
            self.m = m

        def forward(self, onboard, goal, instruction, cctv):
            return self.m(onboard, goal, instruction, cctv if cfg.use_cctv else None)

    s, c = cfg.onboard_size, cfg.cctv_size
    args = (
        torch.zeros(1, s, s, 3, dtype=torch.uint8),
        torch.zeros(1, GOAL_FEATURES),
        torch.zeros(1, 384),
        torch.zeros(1, cfg.n_cctv if cfg.use_cctv else 1, c, c, 3, dtype=torch.uint8),
    )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with contextlib.redirect_stdout(sys.stderr):  # the exporter's progress lines: stdout is the result's
            prog = torch.onnx.export(
                Batch1(model).eval(), args, input_names=list(INPUTS), output_names=["waypoints"], dynamo=True
            )
        proto = prog.model_proto
        meta = {"infravla.spec": json.dumps(dataclasses.asdict(spec)), "infravla.task": task or ""}
        for k, v in meta.items():
            proto.metadata_props.add(key=k, value=v)
        onnx.save(proto, str(tmp))
    return path


class OnnxPolicy:
    """An exported InfraVLA policy run by onnxruntime (the whole forward pass each step)."""

    def __init__(self, path: str | Path):
        ort = _need("onnxruntime")
        self.path = Path(path)
        try:
            self.session = ort.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
        except Exception as e:  # noqa: BLE001 - a file onnxruntime cannot read is the user's input
            raise PolicyError(f"policy {path}: onnxruntime cannot load it: {str(e).splitlines()[0]}") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if "infravla.spec" not in meta:
            raise PolicyError(f"policy {path}: not written by infravla export (no infravla.spec in its metadata)")
        self.spec = PolicySpec(**json.loads(meta["infravla.spec"]))
        self.spec = dataclasses.replace(self.spec, differentiable=False)
        self.task = meta.get("infravla.task") or None
        self._cctv_shape = self.session.get_inputs()[3].shape
        # a file exported before goal_features carried the robot's pose takes the first 5 goal features
        self._goal_width = int(self.session.get_inputs()[1].shape[1])

    def reset(self, scenario=None) -> None:
        pass

    def _feed(self, obs: Observation) -> dict:
        ob, goal, lang, cctv = observation_inputs([obs], self.spec.reads_cctv)
        cctv = cctv if cctv is not None else np.zeros(self._cctv_shape, np.uint8)  # the graph's input exists
        return {
            "onboard": ob.astype(np.uint8),
            "goal": np.ascontiguousarray(goal[:, : self._goal_width], np.float32),
            "instruction": lang.astype(np.float32),
            "cctv": np.ascontiguousarray(cctv, np.uint8),
        }

    def act(self, obs: Observation) -> np.ndarray:
        return self.session.run(None, self._feed(obs))[0][0]
