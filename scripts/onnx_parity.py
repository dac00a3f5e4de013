"""Does an exported ONNX file behave as its torch checkpoint? Same probe verdict, same closed loop?

    python scripts/onnx_parity.py semantic-stage2 spatial-stage2 --out docs/results/onnx_parity.json

For each checkpoint: ``infravla export`` to a temporary folder, then ``infravla probe`` and ``infravla eval
--split test`` (one pass) on the checkpoint and on the exported file, with the same commands a user runs.
Writes, per checkpoint and path (``torch`` / ``onnx``), the evaluation summary, the probe verdict and its
figures, and how many test scenarios end the same way (success, collision, route) on both paths. The
torch path computes the ceiling tokens incrementally and ONNX re-encodes every view each step, so the
two agree to float rounding (waypoints within 1e-4, tests/test_policies.py) and a closed loop may
amplify that; this measures by how much.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

MAX_STEPS = {"semantic": 150, "spatial": 300}  # as the paper tables evaluate each task


def infravla(*args: str) -> dict:
    r = subprocess.run([sys.executable, "-m", "infravla.cli", *args], capture_output=True, text=True)
    if r.returncode not in (0, 1):  # probe exits 1 for a shortcut: a verdict, not a failure
        raise SystemExit(f"infravla {' '.join(args)}: exit {r.returncode}: {r.stderr.strip()[-400:]}")
    return {"code": r.returncode}


def task_of(ckpt: str) -> str:
    from infravla.policy.registry import load

    return load(ckpt).meta["task"]


def outcome(rec: dict) -> tuple:
    return rec["success"], rec["collision"], tuple(rec["aisles"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for ckpt in a.checkpoints:
            task = task_of(ckpt)
            onnx = str(Path(tmp) / f"{Path(ckpt).name}.onnx")
            infravla("export", "--checkpoint", ckpt, "--onnx", onnx)
            records = {}
            for path, policy in (("torch", ckpt), ("onnx", onnx)):
                ev, pr = Path(tmp) / f"{path}-eval.json", Path(tmp) / f"{path}-probe.json"
                print(f"{ckpt} [{path}]: eval, probe ...", file=sys.stderr, flush=True)
                infravla(
                    "eval", "--checkpoint", policy, "--split", "test", "--max-steps", str(MAX_STEPS[task]),
                    "--out", str(ev), "--quiet",
                )  # fmt: skip
                infravla("probe", "--checkpoint", policy, "--task", task, "--out", str(pr), "--quiet")
                e, p = json.loads(ev.read_text()), json.loads(pr.read_text())
                records[path] = e.pop("records")
                results[f"{ckpt}/{path}"] = {
                    **{k: v for k, v in e.items() if not isinstance(v, (dict, list))},
                    "checkpoint": ckpt if path == "torch" else f"{Path(ckpt).name}.onnx",
                    "verdict": p["verdict"],
                    "swap_score": p["swap_score"],
                    "closed_loop_swap_score": p.get("closed_loop_swap_score"),
                    "ablation_other_scene_m": p["ablation"]["other_scene"],
                }
            same = sum(outcome(x) == outcome(y) for x, y in zip(records["torch"], records["onnx"]))
            results[f"{ckpt}/onnx"]["same_outcome_share"] = round(same / len(records["torch"]), 4)
            results[f"{ckpt}/torch"]["same_outcome_share"] = 1.0
    Path(a.out).write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
