"""Success rate per held-out phrasing from ``infravla eval --split phrasing|phrasing-blind --json`` files
(issue 36), as a markdown table with one column per evaluation, or as JSON for docs/results/.

    python scripts/phrasing_table.py --split phrasing stage1=evals/s1.json stage2=evals/s2.json
    python scripts/phrasing_table.py --split phrasing-blind --json stage2=evals/s2-blind.json
"""

import argparse
import json
import re
import sys
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path

from infravla.tasks.phrasings import PHRASING_SPLITS


def per_phrasing(records: list[dict], split: str) -> list[dict]:
    """Rollouts and successes per phrasing, in the split's order (a scenario's name carries its index)."""
    templates = PHRASING_SPLITS[split]
    rows = [{"phrasing": t, "rollouts": 0, "successes": 0} for t in templates]
    for r in records:
        m = re.match(rf"semantic-{re.escape(split)}-p(\d+)-", r["scenario"])
        if m is None:
            raise ValueError(f"record {r['scenario']!r} is not from the {split} split")
        row = rows[int(m.group(1))]
        row["rollouts"] += 1
        row["successes"] += bool(r["success"])
    for row in rows:
        row["sr"] = round(row["successes"] / row["rollouts"], 4) if row["rollouts"] else None
    return rows


def percent(num: int, den: int) -> str:
    """num / den as a percentage with one decimal, rounded half up as the docs write figures."""
    return str((Decimal(100 * num) / Decimal(den)).quantize(Decimal("0.1"), rounding=ROUND_HALF_UP))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--split", choices=sorted(PHRASING_SPLITS), required=True)
    p.add_argument("--json", action="store_true", help="print the per-phrasing figures as JSON")
    p.add_argument("evals", nargs="+", metavar="LABEL=EVAL_JSON")
    a = p.parse_args(argv)
    cols = {}
    for item in a.evals:
        label, _, path = item.partition("=")
        if not path:
            p.error(f"{item!r}: expected LABEL=EVAL_JSON")
        cols[label] = per_phrasing(json.loads(Path(path).read_text())["records"], a.split)
    if a.json:
        print(json.dumps({k: {r["phrasing"]: r["sr"] for r in v} for k, v in cols.items()}, indent=1))
        return 0
    print("| phrasing | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for i, t in enumerate(PHRASING_SPLITS[a.split]):
        cells = [f"{c[i]['successes']} / {c[i]['rollouts']}" for c in cols.values()]
        print(f"| `{t}` | " + " | ".join(cells) + " |")
    totals = [f"**{percent(sum(r['successes'] for r in c), sum(r['rollouts'] for r in c))} %**" for c in cols.values()]
    print("| all | " + " | ".join(totals) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
