"""Keep an ``infravla eval --out`` report's summary in a results file of docs/results/ under a run key, so the
tables built by scripts/build_results.py come from the evaluation itself, not from copied figures.

    python scripts/add_result.py docs/results/semantic_general.json stage2_seed0.phrasing evals/s2-phrasing.json

A dotted key (``run.split``) keeps the summary inside the run's own object, one entry per split.

The summary is every metric of the eval file except its per-rollout records; for a ``phrasing`` or
``phrasing-blind`` evaluation also the SR per phrasing (``per_phrasing``), and for a word split the SR per
word (``per_word``). An existing key is replaced; the file is rewritten atomically.
"""

import argparse
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from phrasing_table import per_phrasing  # noqa: E402

from infravla.files import atomic_write  # noqa: E402
from infravla.tasks.phrasings import PHRASING_SPLITS  # noqa: E402


def summary(doc: dict) -> dict:
    out = {k: v for k, v in doc.items() if k != "records"}
    names = [r["scenario"] for r in doc.get("records", [])]
    for split in PHRASING_SPLITS:
        if names and all(n.startswith(f"semantic-{split}-p") for n in names):
            out["per_phrasing"] = {r["phrasing"]: r["sr"] for r in per_phrasing(doc["records"], split)}
    words: dict[str, list[bool]] = {}
    for r in doc.get("records", []):
        m = re.match(r"semantic-(syn|synblind)-(.+)-(WN|WS|EN|ES)-\d+-", r["scenario"])
        if m:
            words.setdefault(m.group(2), []).append(bool(r["success"]))
    if words and len(words) * 4 <= len(names):
        out["per_word"] = {w: round(sum(v) / len(v), 4) for w, v in words.items()}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", help="docs/results/NAME.json (created if missing)")
    p.add_argument("key", help="the run key to write")
    p.add_argument("eval_json", help="a report written by infravla eval --out")
    a = p.parse_args(argv)
    path = Path(a.results)
    results = json.loads(path.read_text()) if path.exists() else {}
    *parents, leaf = a.key.split(".")
    node = results
    for k in parents:
        node = node.setdefault(k, {})
    node[leaf] = summary(json.loads(Path(a.eval_json).read_text()))
    atomic_write(path, json.dumps(results, indent=1) + "\n")
    print(f"{path}: {a.key} = SR {node[leaf].get('sr')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
