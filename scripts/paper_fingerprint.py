"""A fingerprint of what the `paper` facility produces: dataset content hashes, every test split's
scenario files, ceiling renders, supervisor plans and closed-loop results of the shipped checkpoints.

The facility became data (infravla/facilities/paper.json) with the promise that the paper's warehouse
reproduces bit for bit. This script is how that is checked: run it on the code before a change to the
floor plan and after, and compare; `--check FILE` compares against a saved fingerprint and exits 1 on
any difference, naming it.

    python scripts/paper_fingerprint.py --out /tmp/before.json     # on the old code
    python scripts/paper_fingerprint.py --check /tmp/before.json   # on the new code (about 4 min)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

SPLITS = {
    "semantic": ("test", "ood", "anystart", "synonyms", "phrasing"),
    "spatial": ("test", "ood", "anystart"),
}


def _run(*args: str) -> str:
    return subprocess.run(["infravla", *args], check=True, capture_output=True, text=True).stdout


def _tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.json")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def fingerprint(tmp: Path) -> dict:
    out: dict = {}
    for task, splits in SPLITS.items():
        for split in splits:
            d = tmp / f"{task}-{split}"
            _run("scenario", "testset", "--task", task, "--split", split, "--out", str(d))
            out[f"testset/{task}/{split}"] = _tree_hash(d)
    for task, start in (("semantic", "default"), ("semantic", "mixed"), ("spatial", "default"), ("spatial", "mixed")):
        d = tmp / f"data-{task}-{start}"
        _run(
            "datagen", "--task", task, "--scenes", "3", "--seed", "0", "--workers", "1", "--out", str(d),
            "--start", start, "--start-jitter-m", "0.3", "--start-jitter-deg", "20", "--disturbance", "0.5",
        )  # fmt: skip
        out[f"datagen/{task}/{start}"] = json.loads(_run("dataset", "stats", str(d), "--json"))["content_hash"]
    # closed loop: the first scenarios of each test split with the shipped stage-2 checkpoints
    for task, ckpt, n in (("semantic", "semantic-stage2", 6), ("spatial", "spatial-stage2", 4)):
        src, sub = tmp / f"{task}-test", tmp / f"{task}-subset"
        sub.mkdir()
        for p in sorted(src.glob("*.json"))[:n]:
            (sub / p.name).write_bytes(p.read_bytes())
        res = tmp / f"eval-{task}.json"
        _run("eval", "--checkpoint", ckpt, "--scenarios", str(sub), "--max-steps", "150", "--out", str(res), "--quiet")
        doc = json.loads(res.read_text())
        out[f"eval/{ckpt}"] = hashlib.sha256(json.dumps(doc.get("records", doc), sort_keys=True).encode()).hexdigest()
    out["render-and-plan"] = _render_and_plan(tmp)
    return out


def _render_and_plan(tmp: Path) -> str:
    """Ceiling and on-board renders and the supervisor's plan for the first test scenario of each task."""
    code = r"""
import hashlib, sys
from pathlib import Path
from infravla.sim.config import SimConfig
from infravla.sim.world import Warehouse
from infravla.supervisor.planner import plan
from infravla.tasks.scenario import Scenario
h = hashlib.sha256()
w = Warehouse(SimConfig())
for d in sys.argv[1:]:
    sc = Scenario.load(sorted(Path(d).glob("*.json"))[0])
    w.load(sc)
    h.update(w.render_cctv().tobytes()); h.update(w.render_onboard().tobytes())
    h.update(w.render_cctv_full().tobytes())
    h.update(plan(sc).path.tobytes())
print(h.hexdigest())
"""
    dirs = [str(tmp / "semantic-test"), str(tmp / "spatial-test")]
    return subprocess.run(
        [sys.executable, "-c", code, *dirs], check=True, capture_output=True, text=True
    ).stdout.strip()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="write the fingerprint to this JSON file")
    ap.add_argument("--check", help="compare against this saved fingerprint; exit 1 on a difference")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as t:
        fp = fingerprint(Path(t))
    print(json.dumps(fp, indent=2))
    if a.out:
        Path(a.out).write_text(json.dumps(fp, indent=2) + "\n")
    if a.check:
        want = json.loads(Path(a.check).read_text())
        diff = sorted(k for k in set(want) | set(fp) if want.get(k) != fp.get(k))
        for k in diff:
            print(f"differs: {k}", file=sys.stderr)
        print("the same, bit for bit" if not diff else f"{len(diff)} of {len(want)} differ", file=sys.stderr)
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
